"""CPU ray-casting renderer: Embree (through open3d's RaycastingScene) finds the hits, numpy shades them.

Every pixel's ray goes through its pixel centre (see ``Camera.ray_directions``); surfaces are hit from both
sides; colour is unlit (texture, interpolated vertex colour, or flat colour). Textures are filtered as OpenGL
filters them with the glTF sampler's settings, trilinear mipmapping by default: each hit's mip level comes
from its pixel's ray cone (see ``shading.RayCones``).
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from ..errors import InputError
from ..geometry import Camera, View, rotate_rows
from ..scenes import Scene
from . import shared_camera
from .shading import RayCones, SceneColors, check_part, check_supersample, supersampled

try:
    import open3d as o3d
except ImportError as err:  # open3d's native library needs system libraries, libusb-1.0 among them
    if isinstance(err.__cause__ or err.__context__, KeyboardInterrupt):  # pybind11: "initialization failed"
        raise KeyboardInterrupt from None
    _HINT = ("install the system library libusb-1.0 (Debian/Ubuntu: apt-get install libusb-1.0-0)"
             if "libusb" in str(err) else "install it with pip install open3d-cpu")
    raise InputError("", "renderer.name", f"the raycast renderer needs open3d, which fails to import ({err}); "
                                          f"{_HINT}, or use renderer.name: pybullet") from None

_MISS = o3d.t.geometry.RaycastingScene.INVALID_ID
# Rays per Embree call: a chunk's rays, hits and shading stay within a core's L2 cache. A 4-face 224 px
# cubemap is ~13 % faster cast in such chunks than as one call of 200k rays (in benchmarks/bench_render.py a
# view in a cubemap call now costs what a view alone does).
CAST_CHUNK = 32768


class RaycastRenderer:
    """Renderer and RayCaster for one scene.

    ``threads``: CPU threads open3d may use per call (0 = all cores). The default 1 suits builds, which run one
    renderer per worker process; use 0 for a single interactive renderer.
    ``texture_lod``: mipmapped texture filtering with a level of detail per hit, as OpenGL and habitat-sim do
    (default); False samples every texture at full resolution with its magnification filter (bilinear by
    default), which aliases on distant and grazing surfaces.
    ``supersample``: k casts k x k rays per pixel of ``render`` (at the centres of a k x k grid of sub-pixels,
    each with a k times narrower cone) and box-filters their RGB, misses counting as black; depth stays the
    pixel-centre ray's, so it is the same for every k. 1 (default) is one ray per pixel, as habitat-sim renders.
    ``cast_rays`` is never supersampled.
    Not thread-safe (it reuses its ray buffer): use one renderer per thread.
    """

    name = "raycast"
    device = "open3d-embree cpu"

    def __init__(self, scene: Scene, threads: int = 1, texture_lod: bool = True, supersample: int = 1):
        for index in range(len(scene.parts)):
            check_part(scene, index)
        self.threads = int(threads)
        if self.threads < 0:
            raise InputError("", "renderer.settings.threads",
                             f"expected 0 (all cores) or a positive count, got {threads}")
        if not isinstance(texture_lod, bool):
            raise InputError("", "renderer.settings.texture_lod", f"expected true or false, got {texture_lod!r}")
        self.supersample = check_supersample(supersample)
        self._scene = o3d.t.geometry.RaycastingScene(nthreads=self.threads)
        for part in scene.parts:
            self._scene.add_triangles(o3d.core.Tensor(np.ascontiguousarray(part.vertices, dtype=np.float32)),
                                      o3d.core.Tensor(np.ascontiguousarray(part.faces, dtype=np.uint32)))
        self._colors = SceneColors(scene, texture_lod)
        self._camera_rays: dict[Camera, np.ndarray] = {}
        self._ray_buffer = np.empty((0, 6), np.float32)

    @classmethod
    def check_available(cls) -> str:
        """The device string; open3d is imported with this module, which raises InputError when it cannot."""
        return cls.device

    def render(self, views: Sequence[View]) -> tuple[np.ndarray, np.ndarray]:
        """RGB (N, H, W, 3) uint8 and z-depth (N, H, W) float32 metres (0 = no hit) for views of one camera."""
        def render_at(camera: Camera) -> tuple[np.ndarray, np.ndarray]:
            rgb, depth = self._cast(self._view_rays(views, camera), spread=1.0 / camera.focal)
            shape = (len(views), camera.height, camera.width)
            return rgb.reshape(shape + (3,)), depth.reshape(shape)

        def depth_at(camera: Camera) -> np.ndarray:
            return self._cast_depth(self._view_rays(views, camera)).reshape(len(views), camera.height, camera.width)

        return supersampled(render_at, shared_camera(views), self.supersample, depth_at)

    def cast_rays(self, origins: np.ndarray, directions: np.ndarray,
                  spread: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """origins, directions (..., 3) world frame -> RGB (..., 3) uint8 and hit parameter t (...) float32 in
        units of each direction's length, 0 = no hit. ``spread``: the rays' cone width per unit of t (for unit
        directions, the angular size of the pixel each stands for, radians), for texture level of detail;
        0 samples textures at full resolution."""
        origins, directions = np.broadcast_arrays(np.asarray(origins, np.float32), np.asarray(directions, np.float32))
        shape = origins.shape[:-1]
        rays = self._rays(int(np.prod(shape)))
        rays[:, :3] = origins.reshape(-1, 3)
        rays[:, 3:] = directions.reshape(-1, 3)
        rgb, t = self._cast(rays, float(spread))
        return rgb.reshape(shape + (3,)), t.reshape(shape)

    def close(self) -> None:
        self._scene = None
        self._colors = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def _view_rays(self, views: Sequence[View], camera: Camera) -> np.ndarray:
        """(N * H * W, 6) float32 world rays through the pixel centres of ``camera`` placed at ``views``."""
        directions = self._directions(camera)
        rays = self._rays(len(views) * len(directions)).reshape(len(views), len(directions), 6)
        rays[..., :3] = np.stack([view.origin for view in views])[:, None, :]
        rotate_rows(directions, np.stack([view.rotation for view in views]), out=rays[..., 3:])
        return rays.reshape(-1, 6)

    def _cast(self, rays: np.ndarray, spread: float) -> tuple[np.ndarray, np.ndarray]:
        """(M, 6) float32 rays with cone ``spread`` -> RGB (M, 3) uint8 and t (M,) float32, 0 where nothing is
        hit."""
        if len(rays) <= CAST_CHUNK:
            return self._cast_chunk(rays, spread)
        rgb, t = np.empty((len(rays), 3), np.uint8), np.empty(len(rays), np.float32)
        for start in range(0, len(rays), CAST_CHUNK):
            chunk = slice(start, start + CAST_CHUNK)
            rgb[chunk], t[chunk] = self._cast_chunk(rays[chunk], spread)
        return rgb, t

    def _cast_chunk(self, rays: np.ndarray, spread: float) -> tuple[np.ndarray, np.ndarray]:
        hits = self._scene.cast_rays(o3d.core.Tensor.from_numpy(rays), nthreads=self.threads)
        part_ids = hits["geometry_ids"].numpy()
        hit = part_ids != _MISS
        t = np.where(hit, hits["t_hit"].numpy(), np.float32(0.0))
        every = hit.all()
        if not every and not hit.any():
            return np.zeros((len(rays), 3), np.uint8), t
        select = (lambda array: array) if every else (lambda array: array[hit])
        cones = RayCones(select(t), select(rays[:, 3:]), spread) if spread > 0 else None
        colors = self._colors.shade(select(part_ids), select(hits["primitive_ids"].numpy()),
                                    select(hits["primitive_uvs"].numpy()), cones)
        if every:
            return colors, t
        rgb = np.zeros((len(rays), 3), np.uint8)
        rgb[hit] = colors
        return rgb, t

    def _cast_depth(self, rays: np.ndarray) -> np.ndarray:
        """(M, 6) float32 rays -> t (M,) float32, 0 where nothing is hit; nothing is shaded."""
        t = np.empty(len(rays), np.float32)
        for start in range(0, len(rays), CAST_CHUNK):
            chunk = slice(start, start + CAST_CHUNK)
            hits = self._scene.cast_rays(o3d.core.Tensor.from_numpy(rays[chunk]), nthreads=self.threads)
            t[chunk] = np.where(hits["geometry_ids"].numpy() != _MISS, hits["t_hit"].numpy(), np.float32(0.0))
        return t

    def _directions(self, camera: Camera) -> np.ndarray:
        """(H*W, 3) float32 camera-frame ray directions of ``camera``, computed once per camera."""
        if camera not in self._camera_rays:
            self._camera_rays[camera] = camera.ray_directions().reshape(-1, 3)
        return self._camera_rays[camera]

    def _rays(self, count: int) -> np.ndarray:
        """A reusable (count, 6) float32 ray buffer; grows, never shrinks."""
        if len(self._ray_buffer) < count:
            self._ray_buffer = np.empty((count, 6), np.float32)
        return self._ray_buffer[:count]
