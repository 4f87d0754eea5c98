"""Ray-casting renderer on NVIDIA Warp: the same kernels on a CUDA GPU and on the CPU.

It renders what ``raycast`` renders, pixel for pixel up to float rounding: Warp's mesh BVH
(``wp.Mesh``, ``wp.mesh_query_ray``) finds each pixel's nearest hit, from both sides of every triangle, and the
kernels shade it unlit with the ray caster's tables (``shading.SceneColors``: colour attributes, footprint
normals, mip pyramids, samplers) and its arithmetic: level of detail from the pixel's ray cone, OpenGL's level
selection (``texture_filter.lod_slots``), OpenCV's bilinear filtering (``cv2.remap``: float lerps rounded to
nearest) and level blending (``cv2.blendLinear``). Depth is z-depth in metres, 0 where nothing is hit.

One ``render`` call is one kernel launch for all its views (a builder's chunk of poses with every cube face);
``cast_rays`` is one launch for all its rays. ``device``: "cuda" (the default, the current CUDA device),
"cuda:N" or "cpu" (the same kernels compiled for the CPU by Warp's bundled clang, one thread). A device that
does not start is one InputError line. Kernels compile on first use into Warp's kernel cache
(``WARP_CACHE_PATH``, default ``~/.cache/warp/<version>``) and load from there afterwards.

Warp initialises CUDA in the process that uses it, and CUDA does not survive a fork: ``check_available``
probes in a child process, and local build workers are spawned (``fork_safe = False``).
"""
from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Sequence

import numpy as np

from ..errors import InputError
from ..geometry import Camera, View
from ..scenes import Scene
from . import shared_camera
from .shading import SceneColors, check_part, check_supersample, supersampled

try:
    import warp as wp
except ImportError as err:
    raise InputError("", "renderer.name", f"the warp renderer needs warp-lang ({err}); install it with "
                                          "pip install 'dataforge[gpu]' (or warp-lang), or use renderer.name: "
                                          "raycast") from None

# No fused multiply-adds (CUDA's default): numpy and OpenCV round each product, and so do these kernels.
wp.set_module_options({"fuse_fp": False})

REPEAT, CLAMP_TO_EDGE, MIRRORED_REPEAT = wp.constant(0), wp.constant(1), wp.constant(2)
_WRAPS = {"repeat": REPEAT, "clamp_to_edge": CLAMP_TO_EDGE, "mirrored_repeat": MIRRORED_REPEAT}
NO_HIT_T = wp.constant(1.0e30)  # farthest hit searched, in units of the ray direction's length


# --- the kernels ------------------------------------------------------------------------------------------------


@wp.struct
class SceneArrays:
    """A scene on one device: its BVH and, per triangle (global index = part's face offset + triangle), its
    colour attribute as a + u ab + v ac, its footprint normal and its texture (-1: untextured); per texture its
    sampler and levels; per level its texels' offset into ``texels`` (RGB bytes) and its size."""

    mesh: wp.uint64
    face_a: wp.array(dtype=wp.vec3)
    face_ab: wp.array(dtype=wp.vec3)
    face_ac: wp.array(dtype=wp.vec3)
    face_normal: wp.array(dtype=wp.vec3)
    face_texture: wp.array(dtype=wp.int32)
    texture_level0: wp.array(dtype=wp.int32)  # index of the texture's level 0 in the level tables
    texture_top: wp.array(dtype=wp.int32)
    texture_mag_linear: wp.array(dtype=wp.int32)
    texture_min_linear: wp.array(dtype=wp.int32)
    texture_wrap_s: wp.array(dtype=wp.int32)
    texture_wrap_t: wp.array(dtype=wp.int32)
    texture_nearest_levels: wp.array(dtype=wp.int32)
    texture_split_magnified: wp.array(dtype=wp.int32)
    texture_magnify_below: wp.array(dtype=wp.float32)
    level_offset: wp.array(dtype=wp.int64)
    level_width: wp.array(dtype=wp.int32)
    level_height: wp.array(dtype=wp.int32)
    texels: wp.array(dtype=wp.uint8)


@wp.func
def wrapped(coordinate: float, wrap: int) -> float:
    """``texture_filter._wrapped``."""
    if wrap == REPEAT:
        return coordinate - wp.floor(coordinate)
    if wrap == CLAMP_TO_EDGE:
        return wp.clamp(coordinate, 0.0, 1.0)
    period = coordinate - 2.0 * wp.floor(coordinate * 0.5)
    return 1.0 - wp.abs(period - 1.0)


@wp.func
def texel(scene: SceneArrays, offset: wp.int64, width: int, height: int, row: int, column: int) -> wp.vec3:
    """RGB of a level's texel, row and column taken modulo its size (OpenCV's BORDER_WRAP)."""
    r = ((row % height) + height) % height
    c = ((column % width) + width) % width
    i = offset + wp.int64((r * width + c) * 3)
    return wp.vec3(float(scene.texels[i]), float(scene.texels[i + wp.int64(1)]),
                   float(scene.texels[i + wp.int64(2)]))


@wp.func
def sample_level(scene: SceneArrays, level: int, s: float, t: float, linear: int, wrap_s: int,
                 wrap_t: int) -> wp.vec3:
    """``texture_filter._block_samples`` of one sample: RGB 0..255 (whole numbers) of a level at wrapped s, t."""
    offset = scene.level_offset[level]
    width = scene.level_width[level]
    height = scene.level_height[level]
    x = s * float(width)
    y = t * float(height)
    if linear == 0:
        return texel(scene, offset, width, height, wp.min(int(y), height - 1), wp.min(int(x), width - 1))
    x = x - 0.5
    y = y - 0.5
    if wrap_s != REPEAT:
        x = wp.clamp(x, 0.0, float(width - 1))
    if wrap_t != REPEAT:
        y = wp.clamp(y, 0.0, float(height - 1))
    fx = wp.floor(x)
    fy = wp.floor(y)
    column = int(fx)
    row = int(fy)
    ax = x - fx
    ay = y - fy
    p00 = texel(scene, offset, width, height, row, column)
    p01 = texel(scene, offset, width, height, row, column + 1)
    p10 = texel(scene, offset, width, height, row + 1, column)
    p11 = texel(scene, offset, width, height, row + 1, column + 1)
    top = p00 + ax * (p01 - p00)
    bottom = p10 + ax * (p11 - p10)
    return rounded(top + ay * (bottom - top))


@wp.func
def rounded(rgb: wp.vec3) -> wp.vec3:
    """Rounded to nearest (ties to even), clamped to 0..255: OpenCV's saturate_cast to uint8."""
    return wp.vec3(wp.clamp(wp.rint(rgb[0]), 0.0, 255.0), wp.clamp(wp.rint(rgb[1]), 0.0, 255.0),
                   wp.clamp(wp.rint(rgb[2]), 0.0, 255.0))


@wp.func
def shade(scene: SceneArrays, face: int, u: float, v: float, t: float, direction: wp.vec3, spread: float,
          lod: int) -> wp.vec3:
    """``SceneColors.shade`` of one hit ((u, v) Embree's hit coordinates, ``lod`` 0: no level of detail):
    RGB 0..255 as whole numbers."""
    values = scene.face_ab[face] * u + scene.face_ac[face] * v + scene.face_a[face]
    texture = scene.face_texture[face]
    if texture < 0:  # shading.to_uint8
        return wp.vec3(wp.floor(wp.clamp(values[0] + 0.5, 0.0, 255.0)),
                       wp.floor(wp.clamp(values[1] + 0.5, 0.0, 255.0)),
                       wp.floor(wp.clamp(values[2] + 0.5, 0.0, 255.0)))
    top = scene.texture_top[texture]
    slot = 0
    weight = 0.0
    if lod != 0:  # SceneColors._lod, then texture_filter.lod_slots
        n = scene.face_normal[face]
        facing = wp.abs(n[0] * direction[0] + n[1] * direction[1] + n[2] * direction[2]) / (t * spread)
        detail = -wp.log2(facing)
        position = wp.clamp(detail, 0.0, float(top))
        if scene.texture_nearest_levels[texture] != 0:
            position = wp.clamp(wp.ceil(detail + 0.5) - 1.0, 0.0, float(top))
        level = int(position)
        weight = position - float(level)
        slot = level + 1
        if scene.texture_split_magnified[texture] != 0 and detail <= scene.texture_magnify_below[texture]:
            slot = 0
    wrap_s = scene.texture_wrap_s[texture]
    wrap_t = scene.texture_wrap_t[texture]
    s = wrapped(values[0], wrap_s)
    tt = wrapped(1.0 - values[1], wrap_t)
    level = wp.max(slot - 1, 0)
    linear = scene.texture_min_linear[texture]
    if slot == 0:
        linear = scene.texture_mag_linear[texture]
    first = scene.texture_level0[texture]
    lower = sample_level(scene, first + level, s, tt, linear, wrap_s, wrap_t)
    if slot > 0 and level < top and weight > 0.0:  # MipTexture.sample_slot's cv2.blendLinear
        upper = sample_level(scene, first + level + 1, s, tt, linear, wrap_s, wrap_t)
        keep = 1.0 - weight
        lower = rounded((lower * keep + upper * weight) / (keep + weight + 1.0e-5))
    return lower


@wp.func
def cast(scene: SceneArrays, origin: wp.vec3, direction: wp.vec3, spread: float, lod: int,
         rgb: wp.array2d(dtype=wp.uint8), t_out: wp.array(dtype=float), ray: int):
    hit = wp.mesh_query_ray(scene.mesh, origin, direction, NO_HIT_T)
    colour = wp.vec3(0.0, 0.0, 0.0)
    t = 0.0
    if hit.result:
        t = hit.t
        # Warp's (u, v) weigh the first and second corners, Embree's (shading's) the second and third.
        colour = shade(scene, hit.face, hit.v, 1.0 - hit.u - hit.v, t, direction, spread, lod)
    t_out[ray] = t
    rgb[ray, 0] = wp.uint8(int(colour[0]))
    rgb[ray, 1] = wp.uint8(int(colour[1]))
    rgb[ray, 2] = wp.uint8(int(colour[2]))


@wp.kernel
def render_views(scene: SceneArrays, camera_directions: wp.array(dtype=wp.vec3),
                 origins: wp.array(dtype=wp.vec3), rotations: wp.array(dtype=wp.mat33), spread: float, lod: int,
                 rgb: wp.array2d(dtype=wp.uint8), depth: wp.array(dtype=float)):
    """Every pixel of every view: ray (view, pixel) is the pixel's camera-frame direction (z = -1, so t is
    z-depth) turned by the view's rotation, as ``geometry.rotate_rows`` turns it."""
    view, pixel = wp.tid()
    c = camera_directions[pixel]
    r = rotations[view]
    direction = wp.vec3(c[0] * r[0, 0] + c[1] * r[0, 1] + c[2] * r[0, 2],
                        c[0] * r[1, 0] + c[1] * r[1, 1] + c[2] * r[1, 2],
                        c[0] * r[2, 0] + c[1] * r[2, 1] + c[2] * r[2, 2])
    cast(scene, origins[view], direction, spread, lod, rgb, depth, view * camera_directions.shape[0] + pixel)


@wp.kernel
def cast_ray_list(scene: SceneArrays, origins: wp.array(dtype=wp.vec3), directions: wp.array(dtype=wp.vec3),
                  spread: float, lod: int, rgb: wp.array2d(dtype=wp.uint8), t: wp.array(dtype=float)):
    ray = wp.tid()
    cast(scene, origins[ray], directions[ray], spread, lod, rgb, t, ray)


# --- devices ------------------------------------------------------------------------------------------------------


def check_device_name(device) -> str:
    """The ``device`` setting as given: "cpu", "cuda" or "cuda:N"; InputError on renderer.settings.device."""
    if isinstance(device, str) and (device in ("cpu", "cuda") or (device.startswith("cuda:")
                                                                   and device[5:].isdigit())):
        return device
    raise InputError("", "renderer.settings.device", f"expected \"cuda\", \"cuda:N\" or \"cpu\", got {device!r}")


_started: dict = {}


def start_warp() -> str:
    """Initialise Warp in this process (once); returns what its native library printed on stderr meanwhile
    (e.g. that no CUDA driver was found), which is kept out of the build's output."""
    if "stderr" not in _started:
        wp.config.log_level = wp.LOG_WARNING
        with tempfile.TemporaryFile() as captured:
            sys.stderr.flush()
            saved = os.dup(2)
            os.dup2(captured.fileno(), 2)
            try:
                wp.init()
            finally:
                os.dup2(saved, 2)
                os.close(saved)
            captured.seek(0)
            _started["stderr"] = captured.read().decode(errors="replace").strip()
    return _started["stderr"]


def open_device(device: str):
    """The Warp device named by the ``device`` setting, Warp started; InputError (one line) where it does not
    start here."""
    check_device_name(device)
    notes = start_warp()
    if device == "cpu":
        return wp.get_device("cpu")
    count = wp.get_cuda_device_count()
    index = int(device[5:]) if ":" in device else 0
    if index >= count:
        found = f"Warp found {count} CUDA device{'s' if count != 1 else ''}" + (f": {notes.splitlines()[-1]}"
                                                                                if notes and not count else "")
        raise InputError("", "renderer.settings.device", f"the warp renderer cannot start device {device!r} "
                         f"({found}); use device: cpu to run the same kernels on the CPU, or renderer.name: raycast")
    return wp.get_device(f"cuda:{index}") if ":" in device else wp.get_cuda_device()


def device_label(device) -> str:
    """What renders on a Warp device, for ``meta/info.json``: e.g. "warp 1.20.1 cuda:0 NVIDIA H100 80GB HBM3"
    or "warp 1.20.1 cpu"."""
    return f"warp {wp.__version__} " + (f"{device.alias} {device.name}" if device.is_cuda else "cpu")


_PROBE = ("import sys\n"
          "from dataforge.errors import InputError\n"
          "from dataforge.render import warp_backend as w\n"
          "try:\n"
          "    print(w.device_label(w.open_device(sys.argv[1])))\n"
          "except InputError as err:\n"
          "    print(err.message)\n"
          "    sys.exit(2)\n")


def probe_device(device: str) -> str:
    """``device_label`` of the device, found by a child process (so this one starts no CUDA context and can
    still fork); InputError where the device does not start."""
    check_device_name(device)
    package_root = str(Path(__file__).resolve().parents[2])
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([package_root, os.environ.get("PYTHONPATH", "")])}
    done = subprocess.run([sys.executable, "-c", _PROBE, device], capture_output=True, text=True, timeout=300,
                          env=env)
    lines = done.stdout.strip().splitlines()
    if done.returncode == 2 and lines:
        raise InputError("", "renderer.settings.device", lines[-1])
    if done.returncode != 0 or not lines:
        last = (done.stderr.strip().splitlines() or [f"exit status {done.returncode}"])[-1]
        raise InputError("", "renderer.name", f"the warp renderer cannot start Warp ({last})")
    return lines[-1]


# --- the renderer ---------------------------------------------------------------------------------------------------


class WarpRenderer:
    """Renderer and RayCaster for one scene, on a Warp device.

    ``device``: "cuda" (default: the current CUDA device), "cuda:N" or "cpu". ``texture_lod`` and
    ``supersample``: as raycast's (``RaycastRenderer``). The device's arrays and BVH are made on first use in
    the process that renders (a renderer made before a fork builds its own in the child).
    """

    name = "warp"
    fork_safe = False  # CUDA does not survive a fork of a process that initialised it

    def __init__(self, scene: Scene, device: str = "cuda", texture_lod: bool = True, supersample: int = 1):
        for index in range(len(scene.parts)):
            check_part(scene, index)
        self.device_name = check_device_name(device)
        if not isinstance(texture_lod, bool):
            raise InputError("", "renderer.settings.texture_lod", f"expected true or false, got {texture_lod!r}")
        self.texture_lod = texture_lod
        self.supersample = check_supersample(supersample)
        self._scene = scene
        self._arrays: _DeviceScene | None = None
        self._camera_rays: dict[Camera, object] = {}
        open_device(self.device_name)  # a device that does not start fails here, not at the first render

    @classmethod
    def check_available(cls, device: str = "cuda") -> str:
        """The device string this backend would use here for the ``device`` setting; InputError (one line)
        where that device does not start. Probed in a child process."""
        return probe_device(device)

    @property
    def device(self) -> str:
        """e.g. "warp 1.20.1 cuda:0 NVIDIA H100 80GB HBM3" or "warp 1.20.1 cpu"."""
        return device_label(open_device(self.device_name))

    def render(self, views: Sequence[View]) -> tuple[np.ndarray, np.ndarray]:
        """RGB (N, H, W, 3) uint8 and z-depth (N, H, W) float32 metres (0 = no hit) for views of one camera,
        all cast in one launch."""
        def render_at(camera: Camera) -> tuple[np.ndarray, np.ndarray]:
            arrays = self._device_scene()
            dev = arrays.device
            directions = self._directions(camera, arrays)
            count = len(views) * camera.height * camera.width
            origins = wp.array(np.stack([v.origin for v in views]).astype(np.float32), dtype=wp.vec3, device=dev)
            rotations = wp.array(np.stack([v.rotation for v in views]).astype(np.float32), dtype=wp.mat33,
                                 device=dev)
            rgb, depth = wp.empty((count, 3), dtype=wp.uint8, device=dev), wp.empty(count, dtype=float, device=dev)
            wp.launch(render_views, dim=(len(views), directions.shape[0]), device=dev,
                      inputs=[arrays.scene, directions, origins, rotations, float(np.float32(1.0 / camera.focal)),
                              int(self.texture_lod), rgb, depth])
            shape = (len(views), camera.height, camera.width)
            return rgb.numpy().reshape(shape + (3,)), depth.numpy().reshape(shape)

        return supersampled(render_at, shared_camera(views), self.supersample)

    def cast_rays(self, origins: np.ndarray, directions: np.ndarray,
                  spread: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """As ``RaycastRenderer.cast_rays``: (..., 3) world rays -> RGB (..., 3) uint8 and t (...) float32, 0 =
        no hit; ``spread`` the rays' cone width per unit of t, 0 for full-resolution textures."""
        origins, directions = np.broadcast_arrays(np.asarray(origins, np.float32), np.asarray(directions, np.float32))
        shape = origins.shape[:-1]
        arrays = self._device_scene()
        dev = arrays.device
        count = int(np.prod(shape))
        rgb, t = wp.empty((count, 3), dtype=wp.uint8, device=dev), wp.empty(count, dtype=float, device=dev)
        if count:
            wp.launch(cast_ray_list, dim=count, device=dev,
                      inputs=[arrays.scene, wp.array(origins.reshape(-1, 3), dtype=wp.vec3, device=dev),
                              wp.array(directions.reshape(-1, 3), dtype=wp.vec3, device=dev),
                              float(np.float32(spread)), int(self.texture_lod and spread > 0), rgb, t])
        return rgb.numpy().reshape(shape + (3,)), t.numpy().reshape(shape)

    def close(self) -> None:
        self._arrays = None
        self._camera_rays = {}
        self._scene = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def _device_scene(self) -> "_DeviceScene":
        if self._arrays is None or self._arrays.pid != os.getpid():
            self._arrays = _DeviceScene(self._scene, open_device(self.device_name), self.texture_lod)
            self._camera_rays = {}
        return self._arrays

    def _directions(self, camera: Camera, arrays: "_DeviceScene"):
        """``camera``'s (H*W) camera-frame ray directions on the device, uploaded once per camera."""
        if camera not in self._camera_rays:
            self._camera_rays[camera] = wp.array(camera.ray_directions().reshape(-1, 3), dtype=wp.vec3,
                                                 device=arrays.device)
        return self._camera_rays[camera]


class _DeviceScene:
    """A scene's BVH and shading tables (``SceneColors``'s) on one Warp device, in the process that made them."""

    def __init__(self, scene: Scene, device, texture_lod: bool):
        self.pid, self.device = os.getpid(), device
        colors = SceneColors(scene, texture_lod)
        offsets = np.cumsum([0] + [len(part.vertices) for part in scene.parts])
        points = np.concatenate([np.asarray(p.vertices, np.float32).reshape(-1, 3) for p in scene.parts]
                                or [np.zeros((0, 3), np.float32)])
        indices = np.concatenate([np.asarray(p.faces, np.int64).reshape(-1, 3) + o
                                  for p, o in zip(scene.parts, offsets)] or [np.zeros((0, 3), np.int64)])
        if len(indices) == 0:  # a BVH needs a triangle: one of no area, far away, that no ray hits
            points, indices = np.full((3, 3), 1.0e30, np.float32), np.zeros((1, 3), np.int64)
        levels = [level for texture in colors.textures for level in texture.levels]
        sizes = np.array([level.size for level in levels], np.int64)
        textures = colors.textures

        def per_texture(values, dtype=np.int32):
            values = np.asarray(values, dtype)
            return wp.array(values if len(values) else np.zeros(1, dtype), device=device)

        def vectors(values):
            return wp.array(np.ascontiguousarray(values, np.float32), dtype=wp.vec3, device=device)

        face_count = int(colors.face_offsets[-1])
        self.mesh = wp.Mesh(points=wp.array(points, dtype=wp.vec3, device=device),
                            indices=wp.array(indices.astype(np.int32).ravel(), dtype=wp.int32, device=device))
        a, ab, ac = colors.face_affine
        scene_arrays = SceneArrays()
        scene_arrays.mesh = self.mesh.id
        scene_arrays.face_a, scene_arrays.face_ab, scene_arrays.face_ac = vectors(a), vectors(ab), vectors(ac)
        scene_arrays.face_normal = vectors(colors.footprint_normals if colors.footprint_normals is not None
                                           else np.zeros((face_count, 3), np.float32))
        scene_arrays.face_texture = wp.array(colors.face_texture.astype(np.int32) - 1, device=device)
        scene_arrays.texture_level0 = per_texture(np.cumsum([0] + [len(t.levels) for t in textures])[:-1])
        scene_arrays.texture_top = per_texture([t.top for t in textures])
        scene_arrays.texture_mag_linear = per_texture([t.sampler.mag_filter == "linear" for t in textures])
        scene_arrays.texture_min_linear = per_texture([t.texel_filter == "linear" for t in textures])
        scene_arrays.texture_wrap_s = per_texture([_WRAPS[t.sampler.wrap_s] for t in textures])
        scene_arrays.texture_wrap_t = per_texture([_WRAPS[t.sampler.wrap_t] for t in textures])
        scene_arrays.texture_nearest_levels = per_texture([t.nearest_levels for t in textures])
        scene_arrays.texture_split_magnified = per_texture([t.split_magnified for t in textures])
        scene_arrays.texture_magnify_below = per_texture([t.magnify_below for t in textures], np.float32)
        scene_arrays.level_offset = wp.array(np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)
                                             if levels else np.zeros(1, np.int64), dtype=wp.int64, device=device)
        scene_arrays.level_width = per_texture([level.shape[1] for level in levels])
        scene_arrays.level_height = per_texture([level.shape[0] for level in levels])
        scene_arrays.texels = wp.array(np.concatenate([level.ravel() for level in levels]) if levels
                                       else np.zeros(1, np.uint8), dtype=wp.uint8, device=device)
        self.scene = scene_arrays
