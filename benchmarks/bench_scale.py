"""A scene of Matterport3D size: load time, renderer set-up, ms per cubemap and memory of one worker.

    python benchmarks/bench_scale.py [--rooms 20] [--subdivisions 6] [--texture 1024] [--renderers raycast gl]
    python benchmarks/bench_scale.py --crossover 2 3 4 5 6     # ms per cubemap of each renderer by triangles
    python benchmarks/bench_scale.py --crossover 4 5 --renderers raycast gl gl:occlusion_culling=false

The demo house has 3,276 triangles; an MP3D house has around a million, with dozens of textures. This builds
a glb of ``rooms`` textured rooms in a row (each a box subdivided ``subdivisions`` times: 12 * 4**n
triangles, with its own ``texture`` px JPEG), writes it, then measures what a worker pays for such a scene:
``load_scene`` (glb parsing and texture decoding), creating the raycast renderer (its shading tables), the
first cubemap (Embree builds its BVH then), 4-face 224 px cubemaps from poses in every room, and the memory
the scene holds. The rooms are closed boxes: from inside one, no other is visible, the best case for the gl
renderer's occlusion culling (a real house is seen through its doorways). A renderer may carry settings,
``name:key=value,key=value`` (values in YAML: ``gl:occlusion_culling=false`` is gl with frustum culling only,
the case of a scene that hides nothing from any view).
"""
from __future__ import annotations

import argparse
import gc
import io
import math
import os
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import trimesh
import yaml
from PIL import Image

from memory_sampler import resident_bytes

from dataforge.geometry import Pose
from dataforge.panorama import cubemap_views
from dataforge.render import check_renderer, create_renderer, renderer_factory
from dataforge.scenes import load_scene

ROOM = (4.0, 3.0, 4.0)  # metres: x, y (height), z
FACE = 224
SENSOR_HEIGHT = 1.25


def room_texture(index: int, size: int) -> Image.Image:
    """A size x size JPEG-coded pattern, different for every room."""
    yy, xx = np.mgrid[0:size, 0:size] / size * (8 + index)
    rgb = np.stack([128 + 100 * np.sin(xx * 6), 128 + 100 * np.cos(yy * 5), 128 + 60 * np.sin((xx - yy) * 7)], -1)
    buffer = io.BytesIO()
    Image.fromarray(rgb.astype(np.uint8)).save(buffer, format="JPEG", quality=90)
    return Image.open(io.BytesIO(buffer.getvalue()))


def write_rooms(path: Path, rooms: int, subdivisions: int, texture: int) -> int:
    """Write the glb to ``path``; returns its triangle count."""
    scene = trimesh.Scene()
    for index in range(rooms):
        box = trimesh.creation.box(ROOM)
        for _ in range(subdivisions):
            box = box.subdivide()
        box.invert()  # faces point into the room
        box.apply_translation([index * (ROOM[0] + 0.2), ROOM[1] / 2, 0.0])
        uv = (box.vertices[:, [0, 1]] + box.vertices[:, [2, 2]]) / 2.0
        box.visual = trimesh.visual.TextureVisuals(uv=uv, image=room_texture(index, texture))
        scene.add_geometry(box, geom_name=f"room{index}")
    path.write_bytes(scene.export(file_type="glb"))
    return sum(len(g.faces) for g in scene.geometry.values())


def room_poses(rooms: int, per_room: int = 3) -> list[Pose]:
    """Agent poses spread through every room, facing different ways."""
    rng = np.random.default_rng(0)
    poses = []
    for index in range(rooms):
        centre = index * (ROOM[0] + 0.2)
        for x, z, yaw in rng.uniform([-1.2, -1.2, -math.pi], [1.2, 1.2, math.pi], (per_room, 3)):
            poses.append(Pose([centre + x, 0.0, z], yaw))
    return poses


def rss_mib() -> float:
    """This process's resident memory now, MiB."""
    return resident_bytes(os.getpid()) / 2 ** 20


def timed(function, *args):
    started = time.perf_counter()
    result = function(*args)
    return result, time.perf_counter() - started


def scene_of_rooms(rooms: int, subdivisions: int, texture: int):
    """(Scene, triangles, glb megabytes, load seconds) of ``write_rooms``'s scene, loaded back."""
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "rooms.glb"
        triangles = write_rooms(path, rooms, subdivisions, texture)
        scene, load_s = timed(load_scene, path)
        return scene, triangles, path.stat().st_size / 1e6, load_s


def renderer_spec(spec: str) -> tuple[str, dict]:
    """"gl:occlusion_culling=false,threads=0" -> ("gl", {"occlusion_culling": False, "threads": 0})."""
    name, _, settings = spec.partition(":")
    pairs = [pair.partition("=") for pair in settings.split(",") if pair]
    return name, {key: yaml.safe_load(value) for key, _, value in pairs}


def cubemap_ms(renderer_name: str, scene, rooms: int) -> dict:
    """Set-up and first-cubemap seconds, and the median ms per 4-face 224 px cubemap over poses in every room
    (wall and CPU time) of a renderer (``renderer_spec``)."""
    name, settings = renderer_spec(renderer_name)
    renderer, setup_s = timed(lambda: create_renderer(name, scene, **settings))
    views = [cubemap_views(pose, FACE, SENSOR_HEIGHT) for pose in room_poses(rooms)]
    _, first_s = timed(renderer.render, views[0])  # Embree builds its BVH on the first cast
    wall, cpu = [], []
    for v in views:
        started, cpu_started = time.perf_counter(), time.process_time()
        renderer.render(v)
        wall.append(1e3 * (time.perf_counter() - started))
        cpu.append(1e3 * (time.process_time() - cpu_started))
    renderer.close()
    return {"setup_s": setup_s, "first_s": first_s, "ms": statistics.median(wall), "cpu_ms": statistics.median(cpu),
            "min_ms": min(wall), "max_ms": max(wall), "cubemaps": len(views)}


def crossover(renderers, subdivisions_list, rooms: int = 20, texture: int = 256) -> list[tuple[int, dict]]:
    """(triangles, {renderer: cubemap_ms}) for the rooms scene at each subdivision count."""
    rows = []
    for subdivisions in subdivisions_list:
        scene, triangles, _, _ = scene_of_rooms(rooms, subdivisions, texture)
        rows.append((triangles, {name: cubemap_ms(name, scene, rooms) for name in renderers}))
    return rows


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rooms", type=int, default=20, help="textured rooms (parts) in the scene")
    parser.add_argument("--subdivisions", type=int, default=6, help="times each room's box is subdivided")
    parser.add_argument("--texture", type=int, default=1024, help="texture edge per room, pixels")
    parser.add_argument("--renderers", nargs="+", default=["raycast", "gl"], metavar="NAME[:KEY=VALUE,...]")
    parser.add_argument("--crossover", type=int, nargs="+", metavar="SUBDIVISIONS",
                        help="instead: ms per cubemap of each renderer at these subdivision counts (256 px textures)")
    args = parser.parse_args()
    names = {renderer_spec(spec)[0] for spec in args.renderers}
    for name in names:
        renderer_factory(name)  # imports the backend (open3d, moderngl), which is not the scene's cost
    if "gl" in names:
        print(f"gl device: {check_renderer('gl')}")
    if args.crossover:
        for triangles, results in crossover(args.renderers, args.crossover, args.rooms):
            print(f"{triangles:>9,} triangles: " + ", ".join(
                f"{name} {r['ms']:.1f} ms (CPU {r['cpu_ms']:.1f})" for name, r in results.items()))
        return
    gc.collect()
    base_rss = rss_mib()
    scene, triangles, megabytes, load_s = scene_of_rooms(args.rooms, args.subdivisions, args.texture)
    print(f"scene: {triangles:,} triangles in {len(scene.parts)} parts, {args.rooms} textures of {args.texture} px, "
          f"glb {megabytes:.0f} MB; load_scene {load_s:.2f} s")
    for name in args.renderers:
        r = cubemap_ms(name, scene, args.rooms)
        print(f"{name}: set-up {r['setup_s']:.2f} s, first cubemap {r['first_s']:.2f} s (raycast: with Embree's BVH "
              f"build); 4-face {FACE} px cubemap: median {r['ms']:.1f} ms (CPU {r['cpu_ms']:.1f}) over "
              f"{r['cubemaps']} poses (min {r['min_ms']:.1f}, max {r['max_ms']:.1f})")
        print(f"  RSS now {rss_mib():.0f} MiB, {rss_mib() - base_rss:.0f} MiB more than before loading the scene")


if __name__ == "__main__":
    main()
