"""Helpers of the tests that move an agent through small hand-made scenes."""
import numpy as np
import trimesh

from dataforge.scenes import MeshPart, Scene


def box_scene(*boxes) -> Scene:
    """A 10 x 10 m floor slab (top at y = 0) and axis-aligned boxes given as (lo, hi) corners."""
    meshes = [trimesh.creation.box(bounds=[lo, hi]) for lo, hi in [((-5, -0.1, -5), (5, 0, 5)), *boxes]]
    mesh = trimesh.util.concatenate(meshes)
    return Scene([MeshPart(mesh.vertices.astype(np.float32), mesh.faces.astype(np.int32),
                           np.full(3, 128, np.uint8))], path="boxes")
