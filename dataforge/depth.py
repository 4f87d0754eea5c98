"""Depth maps as images: colour-mapped 8-bit RGB for viewing and models, and 16-bit millimetres for exact storage.

Colour encoding (see ``DepthEncoding.to_dict``, which records everything needed to decode without dataforge):

    n = (d - dmin) / (dmax - dmin)                          mode "linear"
    n = (1/d - 1/dmin) / (1/dmax - 1/dmin)                  mode "inverse" (fine steps near, coarse far)
    n = ln(d / dmin) / ln(dmax / dmin)                      mode "log"     (constant relative step)
    n is clipped to [0, 1]; pixel = palette[round(n * (L - 1))]

The palette has L = 256 colours for "turbo" and "jet" (OpenCV's tables, RGB) and L = 255 grey levels 1..255
for "gray". A pixel with no hit (depth 0, negative or not finite) is black (0, 0, 0), which is in no palette.
Decoding takes the nearest palette colour (or black) to each pixel, so it is exact on lossless images.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import cv2
import numpy as np
from scipy.spatial import cKDTree

from .recipe import DepthConfig

MODES = ("linear", "inverse", "log")
COLORMAPS = {"turbo": cv2.COLORMAP_TURBO, "jet": cv2.COLORMAP_JET, "gray": None}
NO_HIT_RGB = (0, 0, 0)
MAX_MM = 65535


@dataclass(frozen=True)
class DepthEncoding:
    """How depth in metres maps to [0, 1] and to colours: a recipe's ``depth`` section (``from_config``), or
    what a dataset recorded (``from_dict``). Its checks guard recorded data; a recipe's bounds are its own.
    """

    mode: str
    dmin: float
    dmax: float
    colormap: str

    def __post_init__(self):
        if self.mode not in MODES:
            raise ValueError(f"depth encoding mode must be one of {MODES}, got {self.mode!r}")
        if self.colormap not in COLORMAPS:
            raise ValueError(f"colormap must be one of {tuple(COLORMAPS)}, got {self.colormap!r}")
        dmin, dmax = float(self.dmin), float(self.dmax)
        if not (np.isfinite(dmin) and np.isfinite(dmax)) or dmin < 0.0 or dmin >= dmax:
            raise ValueError(f"depth range needs 0 <= dmin < dmax (finite metres), got dmin={self.dmin}, "
                             f"dmax={self.dmax}")
        if self.mode != "linear" and dmin <= 0.0:
            raise ValueError(f"mode {self.mode!r} needs dmin > 0, got dmin={self.dmin}")
        object.__setattr__(self, "dmin", dmin)
        object.__setattr__(self, "dmax", dmax)

    @property
    def levels(self) -> int:
        """Number of colours L; one quantisation step is 1 / (L - 1) in normalised depth."""
        return len(palette(self.colormap))

    def to_dict(self) -> dict[str, Any]:
        """Every parameter, JSON-ready: mode, dmin and dmax (metres), colormap, the palette itself as L RGB
        triples (index i encodes n = i / (L - 1)) and the no-hit colour. Formulas in the module docstring."""
        return {"mode": self.mode, "dmin": self.dmin, "dmax": self.dmax, "colormap": self.colormap,
                "palette": palette(self.colormap).tolist(), "no_hit_rgb": list(NO_HIT_RGB)}

    @classmethod
    def from_config(cls, config: DepthConfig) -> DepthEncoding:
        """The encoding of a recipe's ``depth`` section."""
        return cls(config.encoding, config.dmin, config.dmax, config.colormap)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> DepthEncoding:
        """Inverse of ``to_dict``; a recorded palette must be the one this OpenCV has for the colormap."""
        enc = cls(data["mode"], data["dmin"], data["dmax"], data["colormap"])
        if "palette" in data and not np.array_equal(np.asarray(data["palette"]), palette(enc.colormap)):
            raise ValueError(f"recorded palette differs from this build's {enc.colormap!r} colormap")
        return enc


@lru_cache(maxsize=None)
def palette(colormap: str) -> np.ndarray:
    """(L, 3) uint8 RGB colours of a colormap, index 0 = dmin (read-only)."""
    if colormap not in COLORMAPS:
        raise ValueError(f"colormap must be one of {tuple(COLORMAPS)}, got {colormap!r}")
    if COLORMAPS[colormap] is None:
        colours = np.repeat(np.arange(1, 256, dtype=np.uint8)[:, None], 3, axis=1)
    else:
        ramp = np.arange(256, dtype=np.uint8)[:, None]
        colours = cv2.cvtColor(cv2.applyColorMap(ramp, COLORMAPS[colormap]), cv2.COLOR_BGR2RGB)[:, 0]
    colours.setflags(write=False)
    return colours


def normalize(depth: np.ndarray, enc: DepthEncoding) -> np.ndarray:
    """Depth (...) metres -> (...) float32 in [0, 1] (clipped), NaN where there is no hit (<= 0 or not finite)."""
    d = np.asarray(depth, dtype=np.float64)
    hit = np.isfinite(d) & (d > 0.0)
    d = np.where(hit, d, enc.dmax)  # placeholder keeps log / 1/d quiet
    if enc.mode == "linear":
        n = (d - enc.dmin) / (enc.dmax - enc.dmin)
    elif enc.mode == "inverse":
        n = (1.0 / d - 1.0 / enc.dmin) / (1.0 / enc.dmax - 1.0 / enc.dmin)
    else:
        n = np.log(d / enc.dmin) / np.log(enc.dmax / enc.dmin)
    return np.where(hit, np.clip(n, 0.0, 1.0), np.nan).astype(np.float32)


def denormalize(n: np.ndarray, enc: DepthEncoding) -> np.ndarray:
    """Inverse of ``normalize``: (...) values in [0, 1] -> (...) float32 metres, NaN -> 0 (no hit)."""
    n = np.asarray(n, dtype=np.float64)
    hit = np.isfinite(n)
    n = np.where(hit, n, 0.0)
    if enc.mode == "linear":
        d = enc.dmin + n * (enc.dmax - enc.dmin)
    elif enc.mode == "inverse":
        d = 1.0 / (1.0 / enc.dmin + n * (1.0 / enc.dmax - 1.0 / enc.dmin))
    else:
        d = enc.dmin * (enc.dmax / enc.dmin) ** n
    return np.where(hit, d, 0.0).astype(np.float32)


def encode_rgb(depth: np.ndarray, enc: DepthEncoding) -> np.ndarray:
    """Depth (...) metres, typically (H, W) or (N, H, W) -> (..., 3) uint8 RGB; no hit -> black."""
    n = normalize(depth, enc)
    hit = np.isfinite(n)
    colours = palette(enc.colormap)
    index = np.rint(np.where(hit, n, 0.0) * (len(colours) - 1)).astype(np.intp)
    rgb = colours[index]
    rgb[~hit] = NO_HIT_RGB
    return rgb


def decode_rgb(rgb: np.ndarray, enc: DepthEncoding) -> np.ndarray:
    """(..., 3) uint8 RGB made by ``encode_rgb`` -> (...) float32 metres, 0 where there is no hit.

    Each pixel takes its nearest palette colour (exact on lossless images; also sensible after JPEG).
    """
    rgb = np.asarray(rgb)
    if rgb.dtype != np.uint8 or rgb.ndim < 1 or rgb.shape[-1] != 3:
        raise ValueError(f"expected (..., 3) uint8 RGB, got {rgb.shape} {rgb.dtype}")
    keys, order, tree = _decoder(enc.colormap)
    packed = _pack(rgb)
    pos = np.minimum(np.searchsorted(keys, packed), len(keys) - 1)
    exact = keys[pos] == packed
    index = order[pos]
    if not exact.all():
        misses, inverse = np.unique(packed[~exact], return_inverse=True)
        unpacked = np.stack([misses >> 16, (misses >> 8) & 255, misses & 255], axis=-1)
        index[~exact] = tree.query(unpacked, workers=-1)[1][inverse.ravel()]
    levels = len(keys) - 1  # the last entry of the decoder is the no-hit colour
    n = np.where(index < levels, index / max(levels - 1, 1), np.nan)
    return denormalize(n, enc)


@lru_cache(maxsize=None)
def _decoder(colormap: str) -> tuple[np.ndarray, np.ndarray, cKDTree]:
    """Sorted packed colours, their palette indices (L = no hit) and a KD-tree over palette + no-hit colour."""
    colours = np.concatenate([palette(colormap), np.array([NO_HIT_RGB], dtype=np.uint8)])
    packed = _pack(colours)
    if len(np.unique(packed)) != len(packed):
        raise ValueError(f"colormap {colormap!r} repeats a colour, so it cannot be decoded unambiguously")
    order = np.argsort(packed)
    return packed[order], order, cKDTree(colours.astype(np.float32))


def _pack(rgb: np.ndarray) -> np.ndarray:
    rgb = rgb.astype(np.int32)
    return (rgb[..., 0] << 16) | (rgb[..., 1] << 8) | rgb[..., 2]


def encode_mm(depth: np.ndarray) -> np.ndarray:
    """Depth (...) metres -> (...) uint16 millimetres, rounded; 0 = no hit, hits are at least 1 mm and saturate
    at 65535 mm (65.535 m)."""
    d = np.asarray(depth, dtype=np.float64)
    hit = np.isfinite(d) & (d > 0.0)
    mm = np.clip(np.rint(np.where(hit, d, 0.0) * 1000.0), 1, MAX_MM)
    return np.where(hit, mm, 0).astype(np.uint16)


def decode_mm(mm: np.ndarray) -> np.ndarray:
    """(...) uint16 millimetres -> (...) float32 metres; 0 stays 0 (no hit)."""
    mm = np.asarray(mm)
    if mm.dtype != np.uint16:
        raise ValueError(f"expected uint16 millimetres, got {mm.dtype}")
    return mm.astype(np.float32) / np.float32(1000.0)
