"""Speed of the renderer backends: 224 x 224 RGB + z-depth views, 4-face cubemaps, and ray throughput.

    python benchmarks/bench_render.py [--repeat 3] [--threads 1]
    taskset -c 0 python benchmarks/bench_render.py    # strictly one core (OpenCV's filtering included)

Scenes: a textured room with 200 vertex-coloured and flat boxes built here, and the procedural demo house
when dataforge.synthetic is available. Prints median milliseconds over poses spread through the scene, for
raycast with texture level of detail (the default), without it (full-resolution bilinear textures), pybullet and
gl; for raycast also the casting alone and the CPU time of shading (colouring the hits) per view.
"""
from __future__ import annotations

import argparse
import math
import tempfile
import time

import numpy as np
import open3d as o3d
import trimesh

from dataforge.geometry import Pose
from dataforge.panorama import cubemap_views
from dataforge.render import create_renderer
from dataforge.scenes import MeshPart, Scene

FACE = 224
SENSOR_HEIGHT = 1.25


def cluttered_room(seed: int = 0) -> tuple[Scene, list[Pose]]:
    """A 10 x 3 x 8 m room with a repeating 256 x 256 texture on its walls and 200 boxes, plus agent poses."""
    rng = np.random.default_rng(seed)
    room = trimesh.creation.box((10.0, 3.0, 8.0))
    room.apply_translation([0.0, 1.5, 0.0])
    room.invert()
    yy, xx = np.mgrid[0:256, 0:256]
    texture = np.stack([128 + 100 * np.sin(xx / 9), 128 + 100 * np.cos(yy / 7), 128 + 60 * np.sin((xx - yy) / 11)],
                       -1).astype(np.uint8)
    uv = (room.vertices[:, [0, 1]] + room.vertices[:, [2, 2]]).astype(np.float32) / 2.0
    parts = [MeshPart(room.vertices.astype(np.float32), room.faces.astype(np.int32), np.zeros(3, np.uint8),
                      uv=uv, texture=texture, name="walls")]
    for k in range(200):
        box = trimesh.creation.box(rng.uniform(0.1, 0.8, 3))
        box.apply_translation(rng.uniform([-4.5, 0.0, -3.5], [4.5, 2.5, 3.5]))
        colours = rng.integers(0, 256, (len(box.vertices), 3)).astype(np.uint8) if k % 2 else None
        parts.append(MeshPart(box.vertices.astype(np.float32), box.faces.astype(np.int32),
                              rng.integers(0, 256, 3).astype(np.uint8), vertex_colors=colours))
    poses = [Pose([x, 0.0, z], yaw) for x, z, yaw in rng.uniform([-4, -3, -math.pi], [4, 3, math.pi], (8, 3))]
    return Scene(parts, path="cluttered-room"), poses


def demo_house() -> tuple[Scene, list[Pose]] | None:
    """The seed-0 demo house written to glb and loaded back, with a pose at every room centre."""
    try:
        from dataforge.scenes import load_scene
        from dataforge.synthetic import make_house, write_house
    except ImportError:
        return None
    with tempfile.TemporaryDirectory() as tmp:
        scene = load_scene(write_house(f"{tmp}/house.glb", seed=0))
    rooms = make_house(0).rooms
    poses = [Pose([room.centre[0], 0.0, room.centre[1]], 0.7 * k) for k, room in enumerate(rooms)]
    return scene, poses


def median_ms(fn, calls) -> float:
    fn(calls[0])
    times = []
    for call in calls:
        start = time.perf_counter()
        fn(call)
        times.append(time.perf_counter() - start)
    return 1e3 * float(np.median(times))


def bench_scene(label: str, scene: Scene, poses: list[Pose], repeat: int, threads: int) -> None:
    print(f"{label}: {len(scene.parts)} parts, {scene.triangle_count} triangles")
    cubemaps = [cubemap_views(pose, FACE, SENSOR_HEIGHT) for pose in poses] * repeat
    singles = [[views[1]] for views in cubemaps]
    for backend, settings in (("raycast", {"threads": threads}), ("raycast", {"threads": threads, "texture_lod": False}),
                              ("pybullet", {}), ("gl", {})):
        start = time.perf_counter()
        renderer = create_renderer(backend, scene, **settings)
        build_ms = 1e3 * (time.perf_counter() - start)
        view_ms = median_ms(renderer.render, singles)
        cube_ms = median_ms(renderer.render, cubemaps)
        label = backend + (" (no texture LOD)" if settings.get("texture_lod") is False else "")
        line = (f"  {label:25s} build {build_ms:7.1f} ms | 224x224 view {view_ms:7.2f} ms | "
                f"4-face cubemap {cube_ms:7.2f} ms")
        if backend == "raycast":
            rays = 4 * FACE * FACE
            ray_tensors = [_cubemap_rays(views) for views in cubemaps]
            cast_ms = median_ms(lambda rays: renderer._scene.cast_rays(rays, nthreads=threads), ray_tensors)
            line += (f" | {rays / cube_ms / 1e3:5.1f} Mrays/s shaded, {rays / cast_ms / 1e3:5.1f} Mrays/s cast only"
                     f" | shading {shading_cpu_ms_per_view(renderer, cubemaps[:len(poses)]):5.1f} ms CPU per view")
        print(line)
        renderer.close()


def shading_cpu_ms_per_view(renderer, cubemaps) -> float:
    """Median CPU milliseconds per 224 px view that ``renderer`` (raycast) spends colouring the hits of its cubemap
    calls, the casting itself excluded (CPU time: this part is single-threaded numpy and OpenCV)."""
    from dataforge.render.shading import RayCones

    times = []
    for views in cubemaps:
        tensor = _cubemap_rays(views)
        rays = tensor.numpy()
        hits = {key: value.numpy() for key, value in renderer._scene.cast_rays(tensor, nthreads=renderer.threads).items()}
        hit = hits["geometry_ids"] != o3d.t.geometry.RaycastingScene.INVALID_ID
        cones = RayCones(hits["t_hit"][hit], rays[hit, 3:], 1.0 / views[0].camera.focal)
        start = time.process_time()
        renderer._colors.shade(hits["geometry_ids"][hit], hits["primitive_ids"][hit], hits["primitive_uvs"][hit],
                               cones if renderer._colors.footprint_normals is not None else None)
        times.append(time.process_time() - start)
    return 1e3 * float(np.median(times)) / len(cubemaps[0])


def _cubemap_rays(views) -> o3d.core.Tensor:
    rays = np.concatenate([np.concatenate(view.world_rays(), axis=-1).reshape(-1, 6) for view in views])
    return o3d.core.Tensor.from_numpy(np.ascontiguousarray(rays, np.float32))


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3, help="passes over the poses")
    parser.add_argument("--threads", type=int, default=1, help="raycast threads (0 = all cores)")
    args = parser.parse_args()
    from dataforge.render import check_renderer

    print(f"raycast threads={args.threads}; open3d {o3d.__version__}; gl device: {check_renderer('gl')}")
    bench_scene("cluttered room", *cluttered_room(), args.repeat, args.threads)
    house = demo_house()
    if house is None:
        print("demo house: dataforge.synthetic not available, skipped")
    else:
        bench_scene("demo house (seed 0)", *house, args.repeat, args.threads)


if __name__ == "__main__":
    main()
