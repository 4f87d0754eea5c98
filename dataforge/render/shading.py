"""Unlit surface colour shared by the backends: texture sampling, barycentric interpolation, part checks.

Unlit means a pixel's colour is the surface's own colour (texture, vertex colour or flat material colour) with
no lighting, as Habitat renders MP3D scenes. Textures use the trimesh uv convention: (0, 0) is the bottom-left
corner of the image and uv repeats outside [0, 1].
"""
from __future__ import annotations

import cv2
import numpy as np

from ..errors import InputError
from ..scenes import MeshPart, Scene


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
    if part.uv is not None and part.uv.shape != (n_vertices, 2):
        fail("uv", f"expected shape ({n_vertices}, 2), got {part.uv.shape}")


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


def sample_texture(texture: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear sample of an (H, W, 3) uint8 texture at (N, 2) uv with repeat wrap -> (N, 3) uint8.

    Texel centres sit at ((i + 0.5) / W, 1 - (j + 0.5) / H), as in OpenGL (GL_LINEAR, GL_REPEAT). OpenCV does
    the filtering, with weights quantised to 1/32 texel.
    """
    height, width = texture.shape[:2]
    count = len(uv)
    rows = max(1, -(-count // _REMAP_COLUMNS))
    # cv2.remap takes maps of fewer than 32767 columns, and exact wrapping needs coordinates within one period.
    x = np.zeros(rows * _REMAP_COLUMNS, np.float32)
    y = np.zeros(rows * _REMAP_COLUMNS, np.float32)
    u, v = uv[:, 0], uv[:, 1]
    x[:count] = (u - np.floor(u)) * np.float32(width) - np.float32(0.5)
    y[:count] = (np.floor(v) + np.float32(1.0) - v) * np.float32(height) - np.float32(0.5)  # v = 0: bottom row
    shape = (rows, _REMAP_COLUMNS)
    rgb = cv2.remap(texture, x.reshape(shape), y.reshape(shape), cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
    return rgb.reshape(-1, 3)[:count]


_REMAP_COLUMNS = 1024


class SceneColors:
    """Colour of any surface point of a scene, addressed as (part, triangle, Embree hit coordinates).

    Built once per scene: every triangle stores its colour attribute (uv for textured parts, RGB otherwise) as
    the affine map a + u (b - a) + v (c - a) of the hit coordinates (u, v), so shading N hits takes three
    gathers, four array operations and one texture-filtering call per texture seen.
    """

    def __init__(self, scene: Scene):
        parts = scene.parts
        self.face_offsets = np.cumsum([0] + [len(p.faces) for p in parts]).astype(np.int64)
        corners = np.zeros((int(self.face_offsets[-1]), 3, 3), np.float32)  # uv fills the first 2 channels
        face_texture = np.full(len(corners), -1, np.int32)
        self.textures = []
        for part, start in zip(parts, self.face_offsets):
            faces = slice(start, start + len(part.faces))
            if is_textured(part):
                corners[faces, :, :2] = part.uv[part.faces]
                face_texture[faces] = len(self.textures)
                self.textures.append(np.ascontiguousarray(part.texture, dtype=np.uint8))
            else:
                corners[faces] = part_vertex_rgb(part)[part.faces]
        # (3, F, 3): value at corner a, then b - a and c - a, each contiguous for fast gathers.
        self.face_affine = np.stack([corners[:, 0], corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]])
        # int16 ids sort by radix, several times faster than int32.
        self.face_texture = face_texture.astype(np.int16 if len(self.textures) < 2 ** 15 else np.int32)

    def shade(self, part_ids: np.ndarray, triangle_ids: np.ndarray, hit_uv: np.ndarray) -> np.ndarray:
        """(N,) part index, (N,) triangle index within the part, (N, 2) hit coordinates (u, v), the hit being
        (1-u-v) a + u b + v c of the triangle's corners -> (N, 3) uint8 RGB."""
        faces = np.take(self.face_offsets, part_ids) + triangle_ids
        if not self.textures:
            return to_uint8(self._values(faces, hit_uv))
        texture_ids = np.take(self.face_texture, faces)
        if len(self.textures) == 1 and (texture_ids >= 0).all():
            return sample_texture(self.textures[0], self._values(faces, hit_uv)[:, :2])
        # Hits sorted by texture (untextured first), so that each texture's hits are one contiguous run.
        order = np.argsort(texture_ids, kind="stable")
        values = self._values(np.take(faces, order), np.take(hit_uv, order, axis=0))
        ends = np.cumsum(np.bincount(texture_ids + 1, minlength=len(self.textures) + 1))
        rgb = np.empty((len(faces), 3), np.uint8)
        rgb[:ends[0]] = to_uint8(values[:ends[0]])
        for texture, start, end in zip(self.textures, ends[:-1], ends[1:]):
            if end > start:
                rgb[start:end] = sample_texture(texture, values[start:end, :2])
        position = np.empty_like(order)
        position[order] = np.arange(len(order))
        return np.take(rgb, position, axis=0)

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
