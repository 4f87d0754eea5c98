"""Texture filtering as OpenGL does it: mip pyramids, levels of detail and the glTF sampler's filters and wraps.

A texture's pyramid is built as glGenerateMipmap does: level k + 1 halves level k's width and height (rounded
down, at least 1 texel) with a box filter, down to 1 x 1. A sample's level of detail ``lod`` is log2 of the
number of level-0 texels its pixel's footprint spans (``SceneColors`` computes it from ray cones). As OpenGL:

* ``lod <= c`` magnifies: level 0 with the magnification filter (c = 0.5 for a linear magnification filter
  with a ``nearest_mipmap_*`` minification filter, 0 otherwise);
* otherwise ``<texel>_mipmap_linear`` reads levels floor(lod) and floor(lod) + 1 with the texel filter and
  blends them by lod's fraction (``linear_mipmap_linear`` is trilinear filtering), ``<texel>_mipmap_nearest``
  reads level ceil(lod + 1/2) - 1, and a plain ``nearest`` / ``linear`` reads level 0; levels are clamped to
  the pyramid.

Texel centres sit at ((i + 0.5) / W, 1 - (j + 0.5) / H) in trimesh uv ((0, 0) is the bottom-left corner of the
image), as in OpenGL with the image's first row at t = 0.
"""
from __future__ import annotations

import weakref

import cv2
import numpy as np

from ..gltf_samplers import TextureSampler

_REMAP_COLUMNS = 1024  # cv2.remap takes maps of fewer than 32767 columns
_pyramids: dict[int, tuple[np.ndarray, ...]] = {}


def mip_pyramid(texture: np.ndarray) -> tuple[np.ndarray, ...]:
    """Every level of ``texture``'s (H, W, 3) uint8 pyramid, level 0 being ``texture`` itself.

    Levels 1.. are built once per texture array and kept (read-only) for as long as the array lives, so the
    renderers of one scene share them.
    """
    key = id(texture)
    levels = _pyramids.get(key)
    if levels is None:
        levels = _halvings(texture)
        _pyramids[key] = levels
        weakref.finalize(texture, _pyramids.pop, key, None)
    return (texture,) + levels


def _halvings(texture: np.ndarray) -> tuple[np.ndarray, ...]:
    levels = []
    level = texture
    while level.shape[0] > 1 or level.shape[1] > 1:
        size = (max(1, level.shape[1] // 2), max(1, level.shape[0] // 2))
        # INTER_AREA at an exact halving is the 2 x 2 box mean; an odd edge is area-weighted.
        level = cv2.resize(level, size, interpolation=cv2.INTER_AREA).reshape(size[1], size[0], 3)
        level.setflags(write=False)
        levels.append(level)
    return tuple(levels)


def sample_texture(texture: np.ndarray, uv: np.ndarray, texel_filter: str = "linear", wrap_s: str = "repeat",
                   wrap_t: str = "repeat") -> np.ndarray:
    """Sample one (H, W, 3) uint8 image (a texture or one of its levels) at (N, 2) uv -> (N, 3) uint8.

    ``texel_filter`` "linear" is bilinear between the four nearest texel centres (OpenCV filters, with weights
    quantised to 1/32 texel), "nearest" takes the texel the point falls in. ``wrap_s`` / ``wrap_t``: "repeat",
    "clamp_to_edge" or "mirrored_repeat", for u and v.
    """
    height, width = texture.shape[:2]
    x = _wrapped(uv[:, 0], wrap_s) * np.float32(width)  # texels from the left edge
    y = _wrapped(np.float32(1.0) - uv[:, 1], wrap_t) * np.float32(height)  # texels from the top edge
    if texel_filter == "nearest":
        column = np.minimum(x.astype(np.int32), width - 1)
        row = np.minimum(y.astype(np.int32), height - 1)
        return np.take(texture.reshape(-1, 3), row * width + column, axis=0)
    count = len(uv)
    rows = max(1, -(-count // _REMAP_COLUMNS))
    map_x = np.zeros(rows * _REMAP_COLUMNS, np.float32)
    map_y = np.zeros(rows * _REMAP_COLUMNS, np.float32)
    map_x[:count] = _texel_centre_coordinates(x, width, wrap_s)
    map_y[:count] = _texel_centre_coordinates(y, height, wrap_t)
    shape = (rows, _REMAP_COLUMNS)
    rgb = cv2.remap(texture, map_x.reshape(shape), map_y.reshape(shape), cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_WRAP)
    return rgb.reshape(-1, 3)[:count]


def _wrapped(coordinate: np.ndarray, wrap: str) -> np.ndarray:
    """Texture coordinates folded into [0, 1] (repeat: [0, 1)) as the wrap mode says."""
    if wrap == "repeat":
        return coordinate - np.floor(coordinate)
    if wrap == "clamp_to_edge":
        return np.clip(coordinate, np.float32(0.0), np.float32(1.0))
    period = coordinate - np.float32(2.0) * np.floor(coordinate * np.float32(0.5))  # in [0, 2)
    return np.float32(1.0) - np.abs(period - np.float32(1.0))


def _texel_centre_coordinates(texels: np.ndarray, size: int, wrap: str) -> np.ndarray:
    """Bilinear sample positions for cv2.remap (texel centres at integers). With repeat they stay within one
    period and BORDER_WRAP blends across the seam; otherwise they are clamped to the edge texels' centres,
    where mirroring also repeats the edge texel."""
    centred = texels - np.float32(0.5)
    return centred if wrap == "repeat" else np.clip(centred, np.float32(0.0), np.float32(size - 1))


class MipTexture:
    """A texture, its pyramid and its sampler: samples at uv with a level of detail per sample."""

    def __init__(self, texture: np.ndarray, sampler: TextureSampler = TextureSampler()):
        self.sampler = sampler
        self.levels = mip_pyramid(texture) if sampler.mipmapped else (texture,)
        self.texel_filter = sampler.min_filter.split("_")[0]  # of minified samples
        self.level_filter = sampler.min_filter.rsplit("_", 1)[1] if sampler.mipmapped else None
        self.magnify_below = 0.5 if (sampler.mag_filter == "linear" and self.level_filter
                                     and self.texel_filter == "nearest") else 0.0

    def sample(self, uv: np.ndarray, lod: np.ndarray | None = None) -> np.ndarray:
        """(N, 2) float32 uv and (N,) float32 level of detail (log2 level-0 texels per pixel footprint) ->
        (N, 3) uint8 RGB. Without ``lod`` every sample is magnified: level 0, the magnification filter."""
        if lod is None:
            return self._sample_level(0, uv, self.sampler.mag_filter)
        levels, blend = self._levels(lod)
        if self.sampler.mag_filter != self.texel_filter:
            levels[lod <= self.magnify_below] = -1  # magnified: level 0 with the other filter
        rgb = np.empty((len(uv), 3), np.uint8)
        counts = np.bincount(levels + 1, minlength=len(self.levels) + 1)
        for level in np.flatnonzero(counts) - 1:
            group = slice(None) if counts[level + 1] == len(uv) else np.flatnonzero(levels == level)
            if level < 0:
                rgb[group] = self._sample_level(0, uv[group], self.sampler.mag_filter)
            else:
                rgb[group] = self._blend(level, uv[group], None if blend is None else blend[group])
        return rgb

    def _levels(self, lod: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """Lower level (N,) int16 and the weight (N,) float32 of the level above it (None: no blending)."""
        top = len(self.levels) - 1
        if self.level_filter == "linear":
            position = np.clip(lod, np.float32(0.0), np.float32(top))
            levels = position.astype(np.int16)
            return levels, position - levels
        if self.level_filter == "nearest":
            nearest = np.ceil(lod + np.float32(0.5)) - np.float32(1.0)
            return np.clip(nearest, 0, top).astype(np.int16), None
        return np.zeros(len(lod), np.int16), None

    def _blend(self, level: int, uv: np.ndarray, weight: np.ndarray | None) -> np.ndarray:
        """Samples of ``level``, blended towards ``level + 1`` by ``weight`` (N,) when given."""
        lower = self._sample_level(level, uv, self.texel_filter)
        if weight is None or level + 1 >= len(self.levels) or not weight.any():
            return lower
        upper = self._sample_level(level + 1, uv, self.texel_filter)
        mixed = lower.astype(np.float32)
        mixed += weight[:, None] * (upper.astype(np.float32) - mixed)
        return np.clip(mixed + np.float32(0.5), 0.0, 255.0).astype(np.uint8)

    def _sample_level(self, level: int, uv: np.ndarray, texel_filter: str) -> np.ndarray:
        return sample_texture(self.levels[level], uv, texel_filter, self.sampler.wrap_s, self.sampler.wrap_t)
