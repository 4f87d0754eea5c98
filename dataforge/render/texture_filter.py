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
from typing import Sequence

import cv2
import numpy as np

from ..gltf_samplers import TextureSampler
from ..scenes import mip_chain

_REMAP_COLUMNS = 1024  # cv2.remap takes maps of fewer than 32767 columns
_pyramids: dict[int, tuple[np.ndarray, ...]] = {}


def mip_pyramid(texture: np.ndarray, own_levels: Sequence[np.ndarray] = (),
                chain: Sequence[np.ndarray] | None = None) -> tuple[np.ndarray, ...]:
    """Every level of ``texture``'s (H, W, 3) uint8 pyramid, level 0 being ``texture`` itself, levels 1.. the
    file's ``own_levels`` (``MeshPart.texture_mips``: a KTX2 file's) where it has them and halvings of level 0
    below those (``scenes.mip_chain``), as OpenGL has them after glGenerateMipmap and an upload of the file's
    levels.

    ``chain``: levels 1.. made already (``MeshPart.mip_levels``, mapped from the decoded-scene cache). Without
    it levels 1.. are built once per texture array and kept (read-only) for as long as the array lives, so the
    renderers of one scene share them.
    """
    if chain is not None:
        return (texture, *chain)
    key = id(texture)
    levels = _pyramids.get(key)
    if levels is None:
        levels = mip_chain(texture, own_levels)
        _pyramids[key] = levels
        weakref.finalize(texture, _pyramids.pop, key, None)
    return (texture,) + levels


def sample_texture(texture: np.ndarray, uv: np.ndarray, texel_filter: str = "linear", wrap_s: str = "repeat",
                   wrap_t: str = "repeat") -> np.ndarray:
    """Sample one (H, W, 3) uint8 image (a texture or one of its levels) at (N, 2) uv -> (N, 3) uint8.

    ``texel_filter`` "linear" is bilinear between the four nearest texel centres (OpenCV filters, with weights
    quantised to 1/32 texel), "nearest" takes the texel the point falls in. ``wrap_s`` / ``wrap_t``: "repeat",
    "clamp_to_edge" or "mirrored_repeat", for u and v.
    """
    s, t = _wrapped(uv[:, 0], wrap_s), _wrapped(np.float32(1.0) - uv[:, 1], wrap_t)
    return _block_samples(texture, s, t, texel_filter, wrap_s, wrap_t).reshape(-1, 3)[:len(uv)]


def _wrapped(coordinate: np.ndarray, wrap: str) -> np.ndarray:
    """Texture coordinates folded into [0, 1] (repeat: [0, 1)) as the wrap mode says."""
    if wrap == "repeat":
        return coordinate - np.floor(coordinate)
    if wrap == "clamp_to_edge":
        return np.clip(coordinate, np.float32(0.0), np.float32(1.0))
    period = coordinate - np.float32(2.0) * np.floor(coordinate * np.float32(0.5))  # in [0, 2)
    return np.float32(1.0) - np.abs(period - np.float32(1.0))


def _padded(values: np.ndarray, scale: float = 1.0) -> np.ndarray:
    """(N,) float32 ``values * scale`` laid out as (rows, _REMAP_COLUMNS), padded with zeros: cv2.remap takes
    maps of fewer than 32767 columns."""
    count = len(values)
    rows = max(1, -(-count // _REMAP_COLUMNS))
    out = np.empty(rows * _REMAP_COLUMNS, np.float32)
    np.multiply(values, np.float32(scale), out=out[:count])
    out[count:] = 0.0
    return out.reshape(rows, _REMAP_COLUMNS)


def _block_samples(image: np.ndarray, s: np.ndarray, t: np.ndarray, texel_filter: str, wrap_s: str,
                   wrap_t: str) -> np.ndarray:
    """Samples (rows, _REMAP_COLUMNS, 3) uint8 of ``image`` at wrapped coordinates s (from the left edge) and t
    (from the top edge) in [0, 1], in the layout of ``_padded``."""
    height, width = image.shape[:2]
    x, y = _padded(s, width), _padded(t, height)  # texels from the top-left corner
    if texel_filter == "nearest":
        column = np.minimum(x.astype(np.int32), width - 1)
        row = np.minimum(y.astype(np.int32), height - 1)
        return np.take(image.reshape(-1, 3), row * width + column, axis=0)
    # Texel centres at integers. With repeat, coordinates stay within one period and BORDER_WRAP blends across
    # the seam; otherwise they are clamped to the edge texels' centres (mirroring repeats the edge texel too).
    for coordinate, size, wrap in ((x, width, wrap_s), (y, height, wrap_t)):
        coordinate -= np.float32(0.5)
        if wrap != "repeat":
            np.clip(coordinate, np.float32(0.0), np.float32(size - 1), out=coordinate)
    return cv2.remap(image, x, y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)


def lod_slots(lod: np.ndarray, top, nearest_levels, magnify_below, split_magnified) -> tuple[np.ndarray, np.ndarray]:
    """Where each sample reads, from its level of detail (N,) float32: slot (N,) int16, 0 = magnified (level 0
    with the magnification filter), s >= 1 = level s - 1 with the minification texel filter, and the weight
    (N,) float32 of level s blended in (0 unless levels are linearly blended). The sampler parameters (see
    ``MipTexture``) are scalars or per-sample arrays."""
    position = np.clip(lod, np.float32(0.0), top)
    if np.any(nearest_levels):
        nearest = np.clip(np.ceil(lod + np.float32(0.5)) - np.float32(1.0), np.float32(0.0), top)
        position = np.where(nearest_levels, nearest, position)
    level = position.astype(np.int16)
    weight = position - level
    slot = level + np.int16(1)
    if np.any(split_magnified):
        slot[np.asarray(split_magnified) & (lod <= magnify_below)] = 0
    return slot, weight


class MipTexture:
    """A texture, its pyramid (unless ``mipmaps`` is False or the sampler has none; ``own_levels``: the file's
    levels below level 0, ``chain``: levels 1.. made already, see ``mip_pyramid``) and its sampler, sampled per slot (see ``lod_slots``).

    top: the highest level (0 without mipmapping); nearest_levels: the level is picked, not blended
    (``*_mipmap_nearest``); magnify_below: the level of detail up to which a sample is magnified;
    split_magnified: magnified samples use another texel filter than minified ones.
    """

    def __init__(self, texture: np.ndarray, sampler: TextureSampler = TextureSampler(), mipmaps: bool = True,
                 own_levels: Sequence[np.ndarray] = (), chain: Sequence[np.ndarray] | None = None):
        self.sampler = sampler
        self.levels = mip_pyramid(texture, own_levels, chain) if sampler.mipmapped and mipmaps else (texture,)
        self.top = len(self.levels) - 1
        self.texel_filter = sampler.min_filter.split("_")[0]  # of minified samples
        self.nearest_levels = sampler.min_filter.endswith("_mipmap_nearest")
        self.magnify_below = 0.5 if (sampler.mag_filter == "linear" and sampler.mipmapped
                                     and self.texel_filter == "nearest") else 0.0
        self.split_magnified = sampler.mag_filter != self.texel_filter

    def sample_slot(self, slot: int, uv: np.ndarray, weight: np.ndarray | None = None) -> np.ndarray:
        """(N, 3) uint8 RGB of (N, 2) float32 uv read at ``slot``, blended towards the next level by ``weight``
        (N,) float32 when given."""
        wrap_s, wrap_t = self.sampler.wrap_s, self.sampler.wrap_t
        s, t = _wrapped(uv[:, 0], wrap_s), _wrapped(np.float32(1.0) - uv[:, 1], wrap_t)
        level = max(slot - 1, 0)
        texel_filter = self.sampler.mag_filter if slot == 0 else self.texel_filter
        lower = _block_samples(self.levels[level], s, t, texel_filter, wrap_s, wrap_t)
        if slot > 0 and weight is not None and level < self.top and weight.any():
            upper = _block_samples(self.levels[level + 1], s, t, texel_filter, wrap_s, wrap_t)
            upper_weight = _padded(weight)
            lower = cv2.blendLinear(lower, upper, np.float32(1.0) - upper_weight, upper_weight)
        return lower.reshape(-1, 3)[:len(uv)]
