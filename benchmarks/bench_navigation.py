"""Cost of the walkable grid (``recovery.navigation.NavGrid``) and of the inside-geometry check of poses.

    python benchmarks/bench_navigation.py [--tiles 2] [--storeys 3]

Prints, for the demo house and for a larger multi-floor scene (the demo house tiled ``--tiles`` x ``--tiles``
and stacked ``--storeys`` high, 3 m apart, about the size of a large Matterport house), the grid's build time
on one thread, its cells and edges, the bytes its arrays hold and the peak memory of the build (tracemalloc),
the time of a geodesic query (a fresh goal: one Dijkstra and the string pulling; the queries of the
tiled scene are in its top storey's far tile), and the time of
``Collider.inside_geometry`` per 1000 cameras (the check each build episode's poses go through).
"""
from __future__ import annotations

import argparse
import tempfile
import time
import tracemalloc

import numpy as np

from dataforge.recipe import AgentConfig
from dataforge.recovery import Collider
from dataforge.recovery.navigation import NavGrid
from dataforge.scenes import MeshPart, Scene, load_scene, resolve_scene_path
from dataforge.synthetic import write_demo
from dataforge.trajectories import read_episodes


def tiled(scene: Scene, tiles: int, storeys: int) -> Scene:
    """``scene`` repeated ``tiles`` x ``tiles`` side by side and ``storeys`` high."""
    size = scene.bounds[1] - scene.bounds[0]
    parts = []
    for i in range(tiles):
        for k in range(tiles):
            for level in range(storeys):
                offset = np.array([i * size[0], level * 3.0, k * size[2]], np.float32)
                parts += [MeshPart(p.vertices + offset, p.faces, p.color) for p in scene.parts]
    return Scene(parts, path=f"{scene.path} x{tiles}x{tiles}x{storeys}")


def measure(name: str, scene: Scene, starts: np.ndarray, goals: np.ndarray) -> None:
    began = time.perf_counter()
    grid = NavGrid.for_scene(scene, AgentConfig())
    build_s = time.perf_counter() - began
    tracemalloc.start()  # a second build, traced (tracing slows it down)
    NavGrid.build(Collider(scene, AgentConfig()), scene.bounds)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    held = grid.cells.nbytes + grid.layers.nbytes + sum(
        a.nbytes for a in (grid.graph.data, grid.graph.indices, grid.graph.indptr))
    began = time.perf_counter()
    lengths = [grid.geodesic_distance(s, g) for s, g in zip(starts, goals)]
    query_s = (time.perf_counter() - began) / len(starts)
    cameras = np.repeat(starts, 1000 // len(starts) + 1, axis=0)[:1000] + [0.0, 1.25, 0.0]
    collider = Collider(scene, AgentConfig())
    began = time.perf_counter()
    inside = collider.inside_geometry(cameras, 1.25)
    check_s = time.perf_counter() - began
    bounds = scene.bounds[1] - scene.bounds[0]
    print(f"{name}: {bounds[0]:.1f} x {bounds[2]:.1f} m, {scene.triangle_count} triangles; grid built in "
          f"{build_s:.2f} s, {len(grid.cells)} cells, {grid.graph.nnz} edges, {held / 1e6:.1f} MB held, "
          f"{peak / 1e6:.0f} MB peak; geodesic query {1000 * query_s:.0f} ms (median length "
          f"{np.median(lengths):.2f} m); inside_geometry {1000 * check_s:.1f} ms per 1000 cameras "
          f"({int(inside.sum())} inside)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tiles", type=int, default=2)
    parser.add_argument("--storeys", type=int, default=3)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as folder:
        scenes_root, episodes_dir = write_demo(folder, num_episodes=12)
        episodes = list(read_episodes("r2r_ce", episodes_dir, split="demo"))
        scene = load_scene(resolve_scene_path(scenes_root, episodes[0].scene_id))
    starts = np.array([e.start.position for e in episodes])
    goals = np.array([e.goal for e in episodes])
    measure("demo house", scene, starts, goals)
    big = tiled(scene, args.tiles, args.storeys)
    size = scene.bounds[1] - scene.bounds[0]
    far = [(args.tiles - 1) * size[0], 3.0 * (args.storeys - 1), (args.tiles - 1) * size[2]]
    measure(f"tiled {args.tiles}x{args.tiles}x{args.storeys}", big, starts + far, goals + far)


if __name__ == "__main__":
    main()
