"""``NormalsRenderer``: a dataforge renderer that colours each pixel by the surface normal it sees.

It obeys ``dataforge.render.Renderer`` (``render`` and ``close``) and ``RayCaster`` (``cast_rays``, so
equirect panoramas are cast directly). The normal is the hit triangle's world-frame normal, flipped to face
the camera, mapped to ``RGB = round((n + 1) / 2 * 255)``; depth is z-depth in metres, 0 where nothing is hit.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np
import open3d as o3d

from dataforge.geometry import View
from dataforge.scenes import Scene


class NormalsRenderer:
    """Renderer for one scene. ``threads``: CPU threads open3d may use per call (0 = all cores)."""

    name = "normals"

    def __init__(self, scene: Scene, threads: int = 1):
        self.threads = int(threads)
        self._scene = o3d.t.geometry.RaycastingScene(nthreads=self.threads)
        for part in scene.parts:
            self._scene.add_triangles(o3d.core.Tensor(np.ascontiguousarray(part.vertices, np.float32)),
                                      o3d.core.Tensor(np.ascontiguousarray(part.faces, np.uint32)))

    def render(self, views: Sequence[View]) -> tuple[np.ndarray, np.ndarray]:
        """RGB (N, H, W, 3) uint8 normal colours and z-depth (N, H, W) float32 metres for views of one camera."""
        camera = views[0].camera
        if any(view.camera != camera for view in views):
            raise ValueError("all views of one render() call must share one Camera")
        directions = camera.ray_directions()  # (H, W, 3), z = -1, so t along a ray is its z-depth
        world = np.stack([directions @ view.rotation.T.astype(np.float32) for view in views])
        origins = np.stack([np.broadcast_to(view.origin.astype(np.float32), directions.shape) for view in views])
        return self.cast_rays(origins, world)

    def cast_rays(self, origins: np.ndarray, directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """origins, directions (..., 3) world frame -> RGB (..., 3) uint8 and t (...) float32 in units of each
        direction's length, 0 = no hit."""
        origins, directions = np.broadcast_arrays(np.asarray(origins, np.float32), np.asarray(directions, np.float32))
        rays = np.concatenate([origins, directions], axis=-1).reshape(-1, 6)
        hits = self._scene.cast_rays(o3d.core.Tensor(np.ascontiguousarray(rays)), nthreads=self.threads)
        t = hits["t_hit"].numpy()
        hit = np.isfinite(t)
        normals = hits["primitive_normals"].numpy()
        facing_away = np.einsum("ij,ij->i", normals, rays[:, 3:]) > 0
        normals[facing_away] *= -1.0
        rgb = np.where(hit[:, None], np.rint((normals + 1.0) * 127.5), 0).astype(np.uint8)
        shape = origins.shape[:-1]
        return rgb.reshape(shape + (3,)), np.where(hit, t, 0.0).astype(np.float32).reshape(shape)

    def close(self) -> None:
        self._scene = None
