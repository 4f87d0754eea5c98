"""Scene meshes as plain arrays in the Habitat frame (Y up), loaded with trimesh and cached per process.

A ``Scene`` is a list of ``MeshPart``s, one per material, so every renderer backend shades the same data the
same way and none of them touches trimesh.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class MeshPart:
    """One material's triangles.

    vertices: (V, 3) float32 metres in the Habitat frame (Y up).
    faces: (F, 3) int32 indices into ``vertices``.
    Colour comes from the first of these that is set:
    texture: (H, W, 3) uint8 RGB image, sampled with ``uv``: (V, 2) float32, trimesh convention
        ((0, 0) is the bottom-left corner of the image; values outside [0, 1] repeat).
    vertex_colors: (V, 3) uint8 RGB.
    color: (3,) uint8 RGB flat material colour (always set; the fallback).
    """

    vertices: np.ndarray
    faces: np.ndarray
    color: np.ndarray
    vertex_colors: np.ndarray | None = None
    uv: np.ndarray | None = None
    texture: np.ndarray | None = None
    name: str = ""


@dataclass
class Scene:
    """A loaded scene: its ``parts`` and the ``path`` it came from (for error messages and cache keys)."""

    parts: list[MeshPart]
    path: str = ""

    @property
    def bounds(self) -> np.ndarray:
        """(2, 3) float64 min and max corner in metres."""
        v = np.concatenate([p.vertices for p in self.parts])
        return np.stack([v.min(axis=0), v.max(axis=0)]).astype(np.float64)

    @property
    def triangle_count(self) -> int:
        return sum(len(p.faces) for p in self.parts)
