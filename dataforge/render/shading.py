"""Unlit surface colour shared by the backends: texture sampling, barycentric interpolation, part checks.

Unlit means a pixel's colour is the surface's own colour (texture, vertex colour or flat material colour) with
no lighting, as Habitat renders MP3D scenes. Textures use the trimesh uv convention ((0, 0) is the bottom-left
corner of the image) and are filtered as their sampler says (see ``texture_filter``), with a level of detail
per hit from its ray cone.
"""
from __future__ import annotations

import functools
import hashlib
from pathlib import Path
from typing import Callable, NamedTuple

import numpy as np

from .. import scene_cache
from ..errors import InputError
from ..geometry import Camera
from ..scenes import MeshPart, Scene
from .texture_filter import MipTexture, lod_slots


def check_part(scene: Scene, index: int) -> None:
    """Raise InputError naming ``scene.path`` and the field when part ``index`` has inconsistent arrays."""
    part = scene.parts[index]
    where = f"parts[{index}]" + (f" ({part.name})" if part.name else "")

    def fail(field: str, message: str):
        raise InputError(scene.path, f"{where}.{field}", message)

    n_vertices = len(part.vertices)
    if part.vertices.ndim != 2 or part.vertices.shape[1] != 3:
        fail("vertices", f"expected shape (V, 3), got {part.vertices.shape}")
    if not np.all(np.isfinite(part.vertices)):
        fail("vertices", "contains NaN or infinite coordinates")
    if part.faces.ndim != 2 or part.faces.shape[1] != 3:
        fail("faces", f"expected shape (F, 3), got {part.faces.shape}")
    if part.faces.size and (part.faces.min() < 0 or part.faces.max() >= n_vertices):
        fail("faces", f"indices must lie in [0, {n_vertices}), got [{part.faces.min()}, {part.faces.max()}]")
    if np.asarray(part.color).shape != (3,):
        fail("color", f"expected 3 RGB values, got shape {np.asarray(part.color).shape}")
    if part.vertex_colors is not None and part.vertex_colors.shape != (n_vertices, 3):
        fail("vertex_colors", f"expected shape ({n_vertices}, 3), got {part.vertex_colors.shape}")
    if part.texture is not None:
        if part.uv is None:
            fail("uv", "a textured part needs uv coordinates")
        if part.texture.ndim != 3 or part.texture.shape[2] != 3 or min(part.texture.shape[:2]) < 1:
            fail("texture", f"expected an (H, W, 3) RGB image, got shape {part.texture.shape}")
        try:
            part.sampler
        except InputError as err:
            fail(f"texture_sampler.{err.field.rpartition('.')[2]}", err.message)
        height, width = part.texture.shape[:2]
        if len(part.texture_mips or ()) > max(height, width).bit_length() - 1:
            fail("texture_mips", f"{len(part.texture_mips)} levels below a {width}x{height} level 0, which has "
                                 f"{max(height, width).bit_length() - 1} down to 1 x 1")
        for level, mip in enumerate(part.texture_mips or (), start=1):
            expected = (max(1, height >> level), max(1, width >> level), 3)
            if mip.shape != expected:
                fail("texture_mips", f"level {level} is {mip.shape}, expected {expected} (half the level above)")
    if part.uv is not None and part.uv.shape != (n_vertices, 2):
        fail("uv", f"expected shape ({n_vertices}, 2), got {part.uv.shape}")


def check_supersample(value) -> int:
    """The ``supersample`` setting (rays or samples per pixel side, >= 1) as an int; InputError otherwise."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise InputError("", "renderer.settings.supersample", f"expected a whole number >= 1 (samples per pixel side), "
                                                     f"got {value!r}")
    return int(value)


def supersampled(render_at: Callable[[Camera], tuple[np.ndarray, np.ndarray]], camera: Camera, k: int,
                 depth_at: Callable[[Camera], np.ndarray] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The ``supersample: k`` of a backend: ``render_at(c)`` -> (N, h, w, 3) uint8 RGB and (N, h, w) float32
    depth of the call's views seen through camera ``c``, called with ``camera`` made k times wider and taller
    (same HFOV); its RGB box-filtered to ``camera``'s pixels, misses counting as black, and the depth of each
    pixel centre: the middle sample's for odd k, ``depth_at(camera)`` (default: ``render_at``'s depth) for
    even k, which have no sample there."""
    if k == 1:
        return render_at(camera)
    rgb, depth = render_at(Camera(k * camera.width, k * camera.height, camera.hfov_deg))
    if k % 2:
        depth = np.ascontiguousarray(depth[:, k // 2::k, k // 2::k])
    else:
        depth = depth_at(camera) if depth_at is not None else render_at(camera)[1]
    return box_filter(rgb, k), depth


def box_filter(rgb: np.ndarray, k: int) -> np.ndarray:
    """(N, k H, k W, 3) uint8 -> (N, H, W, 3) uint8: the rounded mean of each k x k block."""
    n, height, width = rgb.shape[0], rgb.shape[1] // k, rgb.shape[2] // k
    blocks = rgb.reshape(n, height, k, width, k, 3)
    return to_uint8(blocks.sum(axis=(2, 4), dtype=np.float32) / np.float32(k * k))


def is_textured(part: MeshPart) -> bool:
    return part.texture is not None and part.uv is not None


def part_vertex_rgb(part: MeshPart) -> np.ndarray:
    """(V, 3) float32 colour per vertex of an untextured part: its vertex colours, else its flat colour."""
    if part.vertex_colors is not None:
        return part.vertex_colors.astype(np.float32)
    return np.broadcast_to(np.asarray(part.color, dtype=np.float32), (len(part.vertices), 3))


def to_uint8(rgb: np.ndarray) -> np.ndarray:
    """Float RGB in [0, 255] -> uint8, rounded to nearest."""
    return np.clip(rgb + 0.5, 0.0, 255.0).astype(np.uint8)


class RayCones(NamedTuple):
    """The cones of rays that hit: the pixel footprint a hit covers is ``t * spread / |n . direction|`` metres
    across for the surface's unit normal n (ray cones with the pixel's spread angle, widened by the incidence).

    t: (N,) float32 hit parameters; directions: (N, 3) float32 world ray directions; spread: the footprint's
    width per unit of t on a surface square to the ray, i.e. the pixel's angular size in radians for unit
    directions, and 1 / focal length in pixels for a pinhole camera's directions scaled to z = -1 (whose t is
    z-depth: the footprint is then exactly OpenGL's pixel-to-pixel step on surfaces parallel to the image).
    """

    t: np.ndarray
    directions: np.ndarray
    spread: float


class SceneColors:
    """Colour of any surface point of a scene, addressed as (part, triangle, Embree hit coordinates).

    Built once per scene (the per-triangle tables once per machine for a scene in the decoded-scene cache, see
    ``shared_face_tables``): every triangle stores its colour attribute (uv for textured parts, RGB otherwise) as
    the affine map a + u (b - a) + v (c - a) of the hit coordinates (u, v), so shading N hits takes three
    gathers, four array operations and one texture-filtering call per texture and mip level seen. With
    ``texture_lod`` each textured triangle also stores its unit normal divided by its level-0 texels per metre
    (see ``footprint_normals``), from which a hit's level of detail is log2 of the level-0 texels across its
    footprint. Without it every texture is sampled at full resolution with its sampler's magnification filter.
    """

    def __init__(self, scene: Scene, texture_lod: bool = True):
        parts = scene.parts
        self.face_offsets = np.cumsum([0] + [len(p.faces) for p in parts]).astype(np.int64)
        self.textures = [MipTexture(np.ascontiguousarray(part.texture, dtype=np.uint8), part.sampler,
                                    mipmaps=texture_lod, own_levels=part.texture_mips or (), chain=part.mip_levels)
                         for part in parts if is_textured(part)]
        tables = shared_face_tables(scene, texture_lod)
        self.face_affine, self.footprint_normals = tables["face_affine"], tables.get("footprint_normals")
        # Hits sort by a key (texture + 1) * slots + slot (slot: see lod_slots), so each texture level's hits are
        # one contiguous run; int16 keys sort by radix, several times faster than int32.
        self.slots = max((texture.top for texture in self.textures), default=0) + 2
        self.key_dtype = np.int16 if (len(self.textures) + 1) * self.slots < 2 ** 15 else np.int32
        self.face_texture = tables["face_texture"].astype(self.key_dtype)  # 0 = untextured
        columns = zip((0, False, 0.0, False), *((t.top, t.nearest_levels, t.magnify_below, t.split_magnified)
                                                  for t in self.textures))
        self._samplers = tuple(_per_texture(list(values), dtype)
                               for values, dtype in zip(columns, (np.float32, bool, np.float32, bool)))

    def shade(self, part_ids: np.ndarray, triangle_ids: np.ndarray, hit_uv: np.ndarray,
              cones: RayCones | None = None) -> np.ndarray:
        """(N,) part index, (N,) triangle index within the part, (N, 2) hit coordinates (u, v), the hit being
        (1-u-v) a + u b + v c of the triangle's corners, and the hits' ray cones (None: no level of detail,
        textures sampled at full resolution) -> (N, 3) uint8 RGB."""
        faces = np.take(self.face_offsets, part_ids) + triangle_ids
        if not self.textures:
            return to_uint8(self._values(faces, hit_uv))
        keys, weight = self._keys(faces, cones)
        counts = np.bincount(keys, minlength=(len(self.textures) + 1) * self.slots)
        runs = np.flatnonzero(counts)
        if len(runs) == 1:
            return self._shade_run(int(runs[0]), self._values(faces, hit_uv), weight)
        order = np.argsort(keys, kind="stable")
        values = self._values(np.take(faces, order), np.take(hit_uv, order, axis=0))
        weight = None if weight is None else np.take(weight, order)
        ends = np.cumsum(counts)
        rgb = np.empty((len(faces), 3), np.uint8)
        for key in runs:
            run = slice(ends[key] - counts[key], ends[key])
            rgb[run] = self._shade_run(int(key), values[run], None if weight is None else weight[run])
        position = np.empty_like(order)
        position[order] = np.arange(len(order))
        return np.take(rgb, position, axis=0)

    def _keys(self, faces: np.ndarray, cones: RayCones | None) -> tuple[np.ndarray, np.ndarray | None]:
        """Per hit, the sort key (below ``slots``: untextured) and the weight of the next mip level (None
        without level of detail: every textured hit is magnified)."""
        textures = np.take(self.face_texture, faces)
        keys = textures * self.key_dtype(self.slots)
        if cones is None or self.footprint_normals is None:
            return keys, None
        top, nearest, magnify_below, split = (p if np.ndim(p) == 0 else np.take(p, textures) for p in self._samplers)
        slot, weight = lod_slots(self._lod(faces, cones), top, nearest, magnify_below, split)
        keys += slot
        return keys, weight

    def _shade_run(self, key: int, values: np.ndarray, weight: np.ndarray | None) -> np.ndarray:
        """(M, 3) uint8 RGB of hits that share one sort key."""
        texture, slot = divmod(key, self.slots)
        if texture == 0:
            return to_uint8(values)
        return self.textures[texture - 1].sample_slot(slot, values[:, :2], weight)

    def _lod(self, faces: np.ndarray, cones: RayCones) -> np.ndarray:
        """(N,) float32 level of detail of the hits: log2 of the level-0 texels across each footprint (+inf
        where the ray grazes the surface; meaningless on untextured triangles)."""
        scaled_normals, directions = np.take(self.footprint_normals, faces, axis=0), cones.directions
        facing = scaled_normals[:, 0] * directions[:, 0]
        facing += scaled_normals[:, 1] * directions[:, 1]
        facing += scaled_normals[:, 2] * directions[:, 2]
        np.abs(facing, out=facing)
        facing /= cones.t * np.float32(cones.spread)
        with np.errstate(divide="ignore"):
            np.log2(facing, out=facing)
        return np.negative(facing, out=facing)

    def _values(self, faces: np.ndarray, hit_uv: np.ndarray) -> np.ndarray:
        """(N, 3) float32 colour attribute at the hits."""
        a, ab, ac = self.face_affine
        values = np.take(ab, faces, axis=0)
        values *= np.ascontiguousarray(hit_uv[:, :1])
        along_ac = np.take(ac, faces, axis=0)
        along_ac *= np.ascontiguousarray(hit_uv[:, 1:])
        values += along_ac
        values += np.take(a, faces, axis=0)
        return values


def shared_face_tables(scene: Scene, texture_lod: bool) -> dict[str, np.ndarray]:
    """``face_tables`` of ``scene``, memory-mapped from the decoded-scene cache (written next to the scene's
    entry by the first process that needs them, named by this module's code) when the scene is cached there:
    one copy per machine, as the scene's textures."""
    if scene.cache_entry is None:
        return face_tables(scene, texture_lod)
    name = f"shading-{'lod' if texture_lod else 'nolod'}-{_code_digest()}"
    entry = scene_cache.derived_entry(Path(scene.cache_entry), name)
    return scene_cache.cached_arrays(entry, lambda: (face_tables(scene, texture_lod), {}))[0]


def face_tables(scene: Scene, texture_lod: bool) -> dict[str, np.ndarray]:
    """Per triangle of the scene, parts one after another: "face_affine" (3, F, 3) float32, the colour
    attribute at corner a, then b - a and c - a (uv in the first 2 channels of a textured part's); "face_texture"
    (F,) int32, 1 + the index of the part's texture among the textured parts, 0 untextured; with
    ``texture_lod`` "footprint_normals" (F, 3) float32 (``footprint_normals``; 0 on untextured parts)."""
    parts = scene.parts
    count = sum(len(p.faces) for p in parts)
    corners = np.zeros((count, 3, 3), np.float32)
    face_texture = np.zeros(count, np.int32)
    normals = np.zeros((count, 3), np.float32) if texture_lod else None
    start, textures = 0, 0
    for part in parts:
        faces = slice(start, start + len(part.faces))
        start += len(part.faces)
        if is_textured(part):
            corners[faces, :, :2] = part.uv[part.faces]
            textures += 1
            face_texture[faces] = textures
            if texture_lod:
                normals[faces] = footprint_normals(part)
        else:
            corners[faces] = part_vertex_rgb(part)[part.faces]
    # Each of a, b - a, c - a contiguous, for fast gathers.
    tables = {"face_affine": np.stack([corners[:, 0], corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]]),
              "face_texture": face_texture}
    if texture_lod:
        tables["footprint_normals"] = normals
    return tables


@functools.cache
def _code_digest() -> str:
    """sha256 (16 hex digits) of this module, which makes the face tables: other code, other tables."""
    return hashlib.sha256(Path(__file__).read_bytes()).hexdigest()[:16]


def _per_texture(values: list, dtype) -> np.ndarray:
    """A per-texture sampler parameter, index 0 for untextured hits: a scalar when every texture has the same
    value (no gather per hit), else an array."""
    if len(set(values[1:])) <= 1:
        return dtype(values[-1]) if dtype is not bool else bool(values[-1])
    return np.asarray(values, dtype)


def footprint_normals(part: MeshPart) -> np.ndarray:
    """(F, 3) float32 per triangle of a textured part: its unit normal divided by its level-0 texels per metre
    along the direction its uv mapping stretches most (the largest singular value of the world-to-texel map;
    OpenGL's level of detail follows the larger of the two screen-axis derivatives, so on a texture stretched
    along one axis it goes by the denser one). 0 for a triangle of no world area; a triangle of no uv area gets
    a large value (every hit on it is magnified)."""
    corners = part.vertices[part.faces].astype(np.float64)
    ab, ac = corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]
    normals = np.cross(ab, ac)
    area2 = np.linalg.norm(normals, axis=1)  # twice the world area
    texels = part.uv[part.faces].astype(np.float64) * np.array(part.texture.shape[1::-1], np.float64)
    # In the plane's orthonormal basis (x along ab): ab = (|ab|, 0), ac = (p, q); texel edges tb, tc. The map
    # M takes (1, 0) -> tb / |ab| and (0, 1) -> (tc - p tb / |ab|) / q.
    length = np.linalg.norm(ab, axis=1)
    safe_length, safe_q = np.maximum(length, 1e-30), np.maximum(area2 / np.maximum(length, 1e-30), 1e-30)
    p = np.einsum("ij,ij->i", ac, ab) / safe_length
    tb, tc = texels[:, 1] - texels[:, 0], texels[:, 2] - texels[:, 0]
    column_x = tb / safe_length[:, None]
    column_y = (tc - p[:, None] * column_x) / safe_q[:, None]
    frobenius2 = (column_x ** 2).sum(1) + (column_y ** 2).sum(1)
    det = column_x[:, 0] * column_y[:, 1] - column_x[:, 1] * column_y[:, 0]
    stretch = np.sqrt(0.5 * (frobenius2 + np.sqrt(np.maximum(frobenius2 ** 2 - 4.0 * det ** 2, 0.0))))
    unit_normals = normals / np.maximum(area2, 1e-30)[:, None]
    return (unit_normals / np.maximum(stretch, 1e-20)[:, None]).astype(np.float32)
