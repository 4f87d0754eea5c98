"""A scene of Matterport3D size: load time, renderer set-up, ms per cubemap and memory of one worker.

    python benchmarks/bench_scale.py [--rooms 20] [--subdivisions 6] [--texture 1024]

The demo house has 3,276 triangles; an MP3D house has around a million, with dozens of textures. This builds
a glb of ``rooms`` textured rooms in a row (each a box subdivided ``subdivisions`` times: 12 * 4**n
triangles, with its own ``texture`` px JPEG), writes it, then measures what a worker pays for such a scene:
``load_scene`` (glb parsing and texture decoding), creating the raycast renderer (its shading tables), the
first cubemap (Embree builds its BVH then), 4-face 224 px cubemaps from poses in every room, and the memory
the scene holds.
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
from PIL import Image

from memory_sampler import resident_bytes

from dataforge.geometry import Pose
from dataforge.panorama import cubemap_views
from dataforge.render import create_renderer, renderer_factory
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


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rooms", type=int, default=20, help="textured rooms (parts) in the scene")
    parser.add_argument("--subdivisions", type=int, default=6, help="times each room's box is subdivided")
    parser.add_argument("--texture", type=int, default=1024, help="texture edge per room, pixels")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "rooms.glb"
        triangles = write_rooms(path, args.rooms, args.subdivisions, args.texture)
        megabytes = path.stat().st_size / 1e6
        renderer_factory("raycast")  # imports open3d, which is not the scene's cost
        gc.collect()
        base_rss = rss_mib()
        scene, load_s = timed(load_scene, path)
    renderer, setup_s = timed(create_renderer, "raycast", scene)
    views = [cubemap_views(pose, FACE, SENSOR_HEIGHT) for pose in room_poses(args.rooms)]
    _, first_s = timed(renderer.render, views[0])  # Embree builds its BVH on the first cast
    times = [timed(renderer.render, v)[1] * 1e3 for v in views]
    rss = rss_mib()
    print(f"scene: {triangles:,} triangles in {len(scene.parts)} parts, {args.rooms} textures of {args.texture} px, "
          f"glb {megabytes:.0f} MB")
    print(f"load_scene {load_s:.2f} s, raycast renderer set-up {setup_s:.2f} s, first cubemap (with Embree's "
          f"BVH build) {first_s:.2f} s")
    print(f"4-face {FACE} px cubemap: median {statistics.median(times):.1f} ms over {len(times)} poses "
          f"(min {min(times):.1f}, max {max(times):.1f})")
    print(f"RSS with the scene and renderer in memory {rss:.0f} MiB, {rss - base_rss:.0f} MiB more than before "
          f"loading it")


if __name__ == "__main__":
    main()
