"""Procedural, seamlessly tiling textures generated in numpy: planks, tiles, stripes and plaster noise.

Every function takes a numpy ``Generator``, a square ``size`` in pixels and a base colour (3,) uint8 RGB and
returns a (size, size, 3) uint8 RGB image whose left/right and top/bottom edges match, so a texture repeated
with UVs beyond [0, 1] shows no seams.
"""
from __future__ import annotations

import numpy as np

TEXTURE_SIZE = 128


def tileable_noise(rng: np.random.Generator, size: int, cells: int) -> np.ndarray:
    """(size, size) float32 smooth value noise in [0, 1] on a ``cells`` x ``cells`` lattice that wraps around."""
    lattice = rng.random((cells, cells), dtype=np.float32)
    coords = np.arange(size, dtype=np.float32) * cells / size
    lo = np.floor(coords).astype(int)
    hi = (lo + 1) % cells
    t = coords - lo
    t = t * t * (3.0 - 2.0 * t)  # smoothstep hides the lattice
    rows = lattice[lo] * (1.0 - t)[:, None] + lattice[hi] * t[:, None]
    return rows[:, lo] * (1.0 - t)[None, :] + rows[:, hi] * t[None, :]


def plaster(rng: np.random.Generator, size: int, colour) -> np.ndarray:
    """Mottled plaster: a few octaves of noise modulating ``colour`` by about +-12 %."""
    noise = sum(tileable_noise(rng, size, cells) / octave
                for octave, cells in enumerate((4, 8, 16, 32), start=1))
    noise = noise / noise.max()
    return _shade(colour, 0.88 + 0.24 * noise)


def stripes(rng: np.random.Generator, size: int, colour, count: int = 8) -> np.ndarray:
    """Vertical wallpaper stripes: ``count`` stripes alternating ``colour`` and a lighter tone, with fine noise."""
    column = (np.arange(size) * count // size) % 2
    light = 1.0 + 0.25 * column.astype(np.float32)
    grain = 0.95 + 0.1 * tileable_noise(rng, size, 32)
    return _shade(colour, light[None, :] * grain)


def tiles(rng: np.random.Generator, size: int, colour, count: int = 4, grout: int = 3) -> np.ndarray:
    """``count`` x ``count`` square tiles with per-tile brightness and light grout lines ``grout`` pixels wide."""
    index = np.arange(size) * count // size
    brightness = 0.9 + 0.2 * rng.random((count, count), dtype=np.float32)
    shade = brightness[index[:, None], index[None, :]] * (0.97 + 0.06 * tileable_noise(rng, size, 16))
    image = _shade(colour, shade)
    in_tile = np.arange(size) % (size // count)
    is_grout = (in_tile[:, None] < grout) | (in_tile[None, :] < grout)
    image[is_grout] = (200, 200, 195)
    return image


def planks(rng: np.random.Generator, size: int, colour, count: int = 4) -> np.ndarray:
    """Wooden floor boards: ``count`` horizontal boards with grain, dark seams and staggered end joints."""
    board_height = size // count
    board = np.arange(size) // board_height
    tone = (0.8 + 0.35 * rng.random(count, dtype=np.float32))[board]
    grain = tileable_noise(rng, size, 8)[:, :1] * 0.6 + tileable_noise(rng, size, 32) * 0.4
    shade = tone[:, None] * (0.85 + 0.3 * grain)
    seam = (np.arange(size) % board_height) < 2
    shade[seam] *= 0.55
    joints = rng.integers(0, size, count)
    shade[np.arange(size), joints[board]] *= 0.55
    return _shade(colour, shade)


def _shade(colour, factor: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8: ``colour`` (3,) scaled by ``factor`` (H, W) and clipped to [0, 255]."""
    rgb = np.asarray(colour, dtype=np.float32)[None, None, :] * factor[..., None]
    return np.clip(np.round(rgb), 0, 255).astype(np.uint8)


PATTERNS = {"plaster": plaster, "stripes": stripes, "tiles": tiles, "planks": planks}
