"""CPU ray-casting renderer: Embree (through open3d's RaycastingScene) finds the hits, numpy shades them.

Every pixel's ray goes through its pixel centre (see ``Camera.ray_directions``); surfaces are hit from both
sides; colour is unlit (texture with bilinear filtering, interpolated vertex colour, or flat colour).
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from ..errors import InputError
from ..geometry import Camera, View, rotate_rows
from ..scenes import Scene
from . import shared_camera
from .shading import SceneColors, check_part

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
    renderer per worker process; use 0 for a single interactive renderer. Not thread-safe (it reuses its ray
    buffer): use one renderer per thread.
    """

    name = "raycast"

    def __init__(self, scene: Scene, threads: int = 1):
        for index in range(len(scene.parts)):
            check_part(scene, index)
        self.threads = int(threads)
        if self.threads < 0:
            raise InputError("", "renderer.settings.threads",
                             f"expected 0 (all cores) or a positive count, got {threads}")
        self._scene = o3d.t.geometry.RaycastingScene(nthreads=self.threads)
        for part in scene.parts:
            self._scene.add_triangles(o3d.core.Tensor(np.ascontiguousarray(part.vertices, dtype=np.float32)),
                                      o3d.core.Tensor(np.ascontiguousarray(part.faces, dtype=np.uint32)))
        self._colors = SceneColors(scene)
        self._camera_rays: dict[Camera, np.ndarray] = {}
        self._ray_buffer = np.empty((0, 6), np.float32)

    def render(self, views: Sequence[View]) -> tuple[np.ndarray, np.ndarray]:
        """RGB (N, H, W, 3) uint8 and z-depth (N, H, W) float32 metres (0 = no hit) for views of one camera."""
        camera = shared_camera(views)
        directions = self._directions(camera)
        rays = self._rays(len(views) * len(directions)).reshape(len(views), len(directions), 6)
        rays[..., :3] = np.stack([view.origin for view in views])[:, None, :]
        rotate_rows(directions, np.stack([view.rotation for view in views]), out=rays[..., 3:])
        rgb, depth = self._cast(rays.reshape(-1, 6))
        shape = (len(views), camera.height, camera.width)
        return rgb.reshape(shape + (3,)), depth.reshape(shape)

    def cast_rays(self, origins: np.ndarray, directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """origins, directions (..., 3) world frame -> RGB (..., 3) uint8 and hit parameter t (...) float32 in
        units of each direction's length, 0 = no hit."""
        origins, directions = np.broadcast_arrays(np.asarray(origins, np.float32), np.asarray(directions, np.float32))
        shape = origins.shape[:-1]
        rays = self._rays(int(np.prod(shape)))
        rays[:, :3] = origins.reshape(-1, 3)
        rays[:, 3:] = directions.reshape(-1, 3)
        rgb, t = self._cast(rays)
        return rgb.reshape(shape + (3,)), t.reshape(shape)

    def close(self) -> None:
        self._scene = None
        self._colors = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def _cast(self, rays: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(M, 6) float32 rays -> RGB (M, 3) uint8 and t (M,) float32, 0 where nothing is hit."""
        if len(rays) <= CAST_CHUNK:
            return self._cast_chunk(rays)
        rgb, t = np.empty((len(rays), 3), np.uint8), np.empty(len(rays), np.float32)
        for start in range(0, len(rays), CAST_CHUNK):
            chunk = slice(start, start + CAST_CHUNK)
            rgb[chunk], t[chunk] = self._cast_chunk(rays[chunk])
        return rgb, t

    def _cast_chunk(self, rays: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        hits = self._scene.cast_rays(o3d.core.Tensor.from_numpy(rays), nthreads=self.threads)
        part_ids = hits["geometry_ids"].numpy()
        hit = part_ids != _MISS
        t = np.where(hit, hits["t_hit"].numpy(), np.float32(0.0))
        if hit.all():
            return self._colors.shade(part_ids, hits["primitive_ids"].numpy(), hits["primitive_uvs"].numpy()), t
        rgb = np.zeros((len(rays), 3), np.uint8)
        if hit.any():
            rgb[hit] = self._colors.shade(part_ids[hit], hits["primitive_ids"].numpy()[hit],
                                          hits["primitive_uvs"].numpy()[hit])
        return rgb, t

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
