"""The GPU benchmark: samples/s of whole builds at 224 px, the warp backend on a GPU against the CPU backends.

    python benchmarks/gpu.py                       # on a GPU machine: a few minutes (docs/gpu.md)
    python benchmarks/gpu.py --device cpu --tiny   # the same run in seconds, Warp's CPU device (a test runs it)

It prints the device, then for the demo house and an MP3D-size stand-in (the demo house tiled 2 x 2, every
triangle subdivided 3 times: about 0.9 M triangles; its 10 textures enlarged to 2048 x 2048), the samples/s of a build (recipes/demo.yaml at 224 px,
the same episodes) with ``warp`` on the device, ``gl`` (where an EGL context starts: NVIDIA's EGL on a GPU
machine, llvmpipe elsewhere) and ``raycast`` on all CPU cores, side by side, each with its time split per
sample (render, encode, write: milliseconds summed over the build's workers; "other" is the rest of the
workers' wall time, workers x wall / samples less those: planning, start-up, steps and rows, waiting). Then the
warp renderer alone in this process (views/s of its batched launches) and the peak GPU memory of that process
(Warp's memory pool high-water mark) and the device memory in use then. The goal (issue 31): >= 1000 samples/s
on one GPU node and >= 10x the same node's CPU raycast.

Builds run in this process's build() (workers are spawned processes for warp and gl); files go to a temporary
folder (under $DATAFORGE_BENCH_DIR if set), removed at the end unless --keep.
"""
from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

import yaml

from bench_build import DEMO_RECIPE, FULL_FACE, bench_dir

from dataforge.builder import build
from dataforge.errors import InputError
from dataforge.geometry import Pose
from dataforge.panorama import cubemap_views
from dataforge.recipe import load_recipe
from dataforge.render import check_renderer, create_renderer
from dataforge.scenes import load_scene
from dataforge.synthetic import demo_scene_id, make_house, write_demo

STAGES = ("render", "encode", "write")


def write_standin(demo_glb: Path, path: Path, subdivisions: int, texture_px: int | None, tiles: int = 2) -> Path:
    """The demo house with every triangle subdivided ``subdivisions`` times (x 4 each), its textures enlarged
    to ``texture_px`` square (None: as they are), tiled ``tiles`` x ``tiles`` (tile (0, 0) where the house
    was, so its episodes still walk inside it), as a glb at ``path``."""
    import trimesh
    from PIL import Image

    house = trimesh.load(demo_glb, force="scene")
    (x0, _, z0), (x1, _, z1) = house.bounds
    dense, enlarged = {}, {}
    for name, mesh in house.geometry.items():
        for _ in range(subdivisions):
            mesh = mesh.subdivide()
        material = getattr(mesh.visual, "material", None)
        image = getattr(material, "baseColorTexture", None)
        if texture_px and image is not None:
            if id(image) not in enlarged:
                enlarged[id(image)] = image.resize((texture_px, texture_px), Image.BILINEAR)
            material.baseColorTexture = enlarged[id(image)]
        dense[name] = mesh
    town = trimesh.Scene()
    for i in range(tiles):
        for j in range(tiles):
            shift = trimesh.transformations.translation_matrix([i * (x1 - x0 + 1.0), 0.0, j * (z1 - z0 + 1.0)])
            for node in house.graph.nodes_geometry:
                transform, name = house.graph[node]
                town.add_geometry(dense[name], node_name=f"{node}_{i}_{j}", transform=shift @ transform)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(town.export(file_type="glb"))
    return path


def benchmark_recipe(path: Path, episodes_dir: Path, face: int):
    """recipes/demo.yaml reading the demo episodes as R2R-CE files (so that another house can stand at their
    scene path), at ``face`` px."""
    data = yaml.safe_load(DEMO_RECIPE.read_text())
    data["inputs"] = {"format": "r2r_ce", "path": str(episodes_dir), "split": "demo", "up_axis": "y"}
    data["panorama"]["face_size"] = face
    data["camera"].update(width=face, height=face)
    data["output"]["shard_bytes"] = "64MB"
    data["progress"] = False
    path.write_text(yaml.safe_dump(data))
    return load_recipe(path)


def build_row(recipe, scenes_root: Path, out: Path, backend: str, settings: dict, workers: int, limit: int) -> dict:
    """One build of the benchmark's episodes on ``scenes_root``'s house: samples/s and ms per sample by stage."""
    overrides = {"renderer.name": backend, "renderer.settings": settings, "inputs.scenes_root": str(scenes_root),
                 "inputs.limit": limit, "workers": workers}
    started = time.perf_counter()
    summary = build(recipe.with_overrides(out=out, overrides=overrides), progress=False, overwrite=True)
    seconds = time.perf_counter() - started
    stages = {name: 1e3 * summary.timings.get(name, 0.0) / summary.samples for name in STAGES}
    stages["other"] = max(0.0, 1e3 * seconds * workers / summary.samples - sum(stages.values()))
    return {"samples": summary.samples, "per_s": summary.samples / seconds, "ms": stages}


def warp_alone(scene_path: Path, device: str, face: int, chunk_poses: int, repeats: int) -> dict:
    """The warp renderer in this process: views/s of one launch of ``chunk_poses`` cubemaps, repeated, and
    the device's memory (Warp's pool high-water mark; the device's memory in use)."""
    import warp as wp

    scene = load_scene(scene_path)
    rooms = make_house(0).rooms
    poses = [Pose([rooms[k % len(rooms)].centre[0], 0.0, rooms[k % len(rooms)].centre[1]], 0.4 * k)
             for k in range(chunk_poses)]
    views = [view for pose in poses for view in cubemap_views(pose, face, 1.25)]
    with create_renderer("warp", scene, device=device) as renderer:
        renderer.render(views)  # kernels loaded, scene uploaded
        started = time.perf_counter()
        for _ in range(repeats):
            renderer.render(views)
        seconds = time.perf_counter() - started
        wp_device = wp.get_device(renderer.device_name)
        memory = {}
        if wp_device.is_cuda:
            memory = {"pool_high_mib": wp.get_mempool_used_mem_high(wp_device) / 2 ** 20
                      if wp.is_mempool_enabled(wp_device) else None,
                      "in_use_mib": (wp_device.total_memory - wp_device.free_memory) / 2 ** 20}
    return {"views_per_s": repeats * len(views) / seconds, "rays_per_s": repeats * len(views) * face * face / seconds,
            "triangles": sum(len(p.faces) for p in scene.parts), **memory}


def encoding_alone(scene_path: Path, face: int, poses: int, repeats: int) -> dict[int, float]:
    """ms per pose to encode a batch of ``poses`` rendered demo-house poses (4 faces and the monocular frame,
    recipes/demo.yaml's codecs) on 1 thread and on ``samples.ENCODE_THREADS``."""
    from concurrent.futures import ThreadPoolExecutor

    from dataforge import samples

    recipe = load_recipe(DEMO_RECIPE)
    scene = load_scene(scene_path)
    rooms = make_house(0).rooms
    with create_renderer("raycast", scene) as renderer:
        rendered = []
        for k in range(poses):
            pose = Pose([rooms[k % len(rooms)].centre[0], 0.0, rooms[k % len(rooms)].centre[1]], 0.5 * k)
            rgb, depth = renderer.render(cubemap_views(pose, face, 1.25))
            rendered.append(samples.RenderedPose(rgb[0], rgb, depth, 0))
    times = {}
    for threads in sorted({1, samples.ENCODE_THREADS}):
        samples._pool.update(pid=os.getpid(), pool=ThreadPoolExecutor(threads))
        encoder = samples.PoseEncoder(recipe, samples.Timings())
        started = time.perf_counter()
        for _ in range(repeats):
            encoder.encode(rendered)
        times[threads] = 1e3 * (time.perf_counter() - started) / (repeats * poses)
    samples._pool.clear()
    return times


def row_text(scene: str, backend: str, workers: int, row: dict | str) -> str:
    if isinstance(row, str):
        return f"{scene:<24} {backend:<22} {workers:>3}  {row}"
    ms = row["ms"]
    return (f"{scene:<24} {backend:<22} {workers:>3}  {row['per_s']:>9.1f}  "
            + "  ".join(f"{ms[name]:>7.1f}" for name in (*STAGES, "other")) + f"  {row['samples']:>6}")


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--device", default="cuda", help="the warp backend's device: cuda, cuda:N or cpu")
    parser.add_argument("--tiny", action="store_true", help="seconds, not minutes: 32 px, 1 episode, 1 worker")
    parser.add_argument("--episodes", type=int, default=24, help="episodes each build renders")
    parser.add_argument("--gpu-workers", type=int, default=None,
                        help="warp build workers, all on the one device (default: one per core, at most 16: "
                             "encoding and rows take CPU time that a GPU does not)")
    parser.add_argument("--backends", default="warp,gl,raycast", help="comma-separated, of warp, gl, raycast")
    parser.add_argument("--keep", action="store_true", help="keep the benchmark files")
    args = parser.parse_args()
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    face = 32 if args.tiny else FULL_FACE
    episodes = 1 if args.tiny else args.episodes
    wanted = args.backends.split(",")
    cpu_workers = 1 if args.tiny else cores
    gpu_workers = 1 if args.tiny else (args.gpu_workers or min(16, cores))
    subdivisions = 1 if args.tiny else 3

    try:
        device = check_renderer("warp", {"device": args.device})
    except InputError as err:
        sys.exit(f"warp: {err.one_line()}")
    print(f"device: {device}; CPU: {cores} cores ({platform.processor() or platform.machine()}); "
          f"face {face} px, {episodes} episodes per build", flush=True)
    with bench_dir("gpu", args.keep) as root:
        demo_scenes, episodes_dir = write_demo(root / "demo", seed=0, num_episodes=episodes, up_axis="y")
        standin_scenes = root / "standin"
        write_standin(demo_scenes / demo_scene_id(0), standin_scenes / demo_scene_id(0), subdivisions,
                      None if args.tiny else 2048)
        recipe = benchmark_recipe(root / "recipe.yaml", episodes_dir, face)
        gl_device = gl_error = None
        if "gl" in wanted:
            try:
                gl_device = check_renderer("gl")
            except InputError as err:
                gl_error = err.one_line()
        backends = [row for row in [("warp", f"warp {args.device}", {"device": args.device}, gpu_workers),
                                    ("gl", f"gl {(gl_device or '')[:19]}", {}, cpu_workers),
                                    ("raycast", "raycast cpu", {}, cpu_workers)] if row[0] in wanted]
        print(f"{'scene':<24} {'backend':<22} {'wrk':>3}  {'samples/s':>9}  "
              + "  ".join(f"{name:>7}" for name in (*STAGES, "other")) + "  samples   (ms per sample)", flush=True)
        rates = {}
        for label, scenes_root in (("demo house", demo_scenes), ("MP3D-size stand-in", standin_scenes)):
            for backend, shown, settings, workers in backends:
                if backend == "gl" and gl_error is not None:
                    print(row_text(label, "gl", workers, f"did not start: {gl_error}"), flush=True)
                    continue
                row = build_row(recipe, scenes_root, root / "out" / backend, backend, settings, workers, episodes)
                rates[label, backend] = row["per_s"]
                print(row_text(label, shown, workers, row), flush=True)
        for label, scenes_root in (("demo house", demo_scenes), ("MP3D-size stand-in", standin_scenes)) \
                if "warp" in wanted else ():
            alone = warp_alone(scenes_root / demo_scene_id(0), args.device, face, 8, 2 if args.tiny else 20)
            memory = (f"peak GPU memory {alone['pool_high_mib']:.0f} MiB (Warp's pool high-water mark), "
                      f"{alone['in_use_mib']:.0f} MiB in use on the device" if "in_use_mib" in alone
                      else "GPU memory: none (CPU device)")
            print(f"warp alone, {label} ({alone['triangles']} triangles): {alone['views_per_s']:.0f} views/s, "
                  f"{alone['rays_per_s'] / 1e6:.1f} Mrays/s in launches of 32 views; {memory}", flush=True)
        encode_ms = encoding_alone(demo_scenes / demo_scene_id(0), face, 8, 1 if args.tiny else 5)
        print("encoding alone, a batch of 8 poses: " + ", ".join(
            f"{ms:.1f} ms per pose on {threads} thread{'s' if threads > 1 else ''}" for threads, ms in encode_ms.items()),
            flush=True)
        for label in ("demo house", "MP3D-size stand-in") if {"warp", "raycast"} <= set(wanted) else ():
            warp_rate, cpu_rate = rates[label, "warp"], rates[label, "raycast"]
            print(f"{label}: warp {warp_rate:.1f} samples/s = {warp_rate / cpu_rate:.1f}x raycast on {cpu_workers} "
                  f"cores; goal >= 1000 samples/s and >= 10x: "
                  f"{'yes' if warp_rate >= 1000 and warp_rate >= 10 * cpu_rate else 'no'}", flush=True)


if __name__ == "__main__":
    main()
