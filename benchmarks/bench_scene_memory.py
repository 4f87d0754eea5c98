"""Memory of workers rendering a scene of Matterport3D size: per worker (VmHWM, PSS) and per machine (PSS
summed over the workers), raycast and gl, one scene and a worker moving between 4 scenes.

    python benchmarks/bench_scene_memory.py [--workers 1 2 4] [--gl-workers 1 2] [--renderers raycast gl]

The stand-in (generated here, ``write_standin``): 4 demo houses tiled 2 x 2, every mesh subdivided
(``--subdivisions``: 4**n triangles each), every wall and floor with its own ``--texture`` px JPEG (the demo
pattern enlarged), Z-up as Matterport's glb files are; about a million triangles and 38 textures with the
defaults, 224 px cubemaps (R2R-CE's camera). Its untextured copy has the same triangles in flat colours: the
memory of N workers on it is what the geometry and the renderers cost without textures. The scenes a worker
moves between are 4 such stand-ins, each with textures of its own (the patterns rolled sideways), of one size.

Each worker is a fresh process that does what a build's worker does (``worker._renderer`` for each scene's
``ShardPlan``, which lets go of a scene before it loads the next), renders ``--cubemaps`` cubemaps per scene,
then reports its VmHWM and PSS (``/proc/<pid>/status``, ``smaps_rollup``) and waits: the N workers' PSS is read
while all of them are alive (PSS divides each shared page between the processes that map it, so the sum is
what the machine holds for them). The decoded-scene cache is warmed first by one process (a build's second
worker finds it so); ``--cold`` also times one worker that decodes into an empty cache.
"""
from __future__ import annotations

import argparse
import io
import json
import os
import shutil
import subprocess
import sys
import time
from contextlib import nullcontext
from pathlib import Path

import cv2
import numpy as np
import trimesh
from PIL import Image

from bench_build import bench_dir
from memory_sampler import proportional_bytes

MIB, GIB = 2 ** 20, 2 ** 30
FACE = 224
SENSOR_HEIGHT = 1.25
HOUSE_PITCH_M = 30.0  # the demo houses fit within 30 m; tiled 2 x 2 this far apart
HOUSE_SEEDS = (0, 1, 2, 3)
SCENES = 4  # stand-ins a worker moves between: the same houses, each with textures of its own
VARIANT_SHIFT_PX = 97  # how far each stand-in's textures are rolled from the one before's


def enlarged_texture(image: Image.Image, size: int, variant: int = 0) -> Image.Image:
    """The demo's tileable pattern enlarged to ``size`` px (rolled sideways by ``variant`` steps), JPEG-coded as
    MP3D's textures are."""
    pixels = cv2.resize(np.asarray(image.convert("RGB")), (size, size), interpolation=cv2.INTER_CUBIC)
    pixels = np.roll(pixels, variant * VARIANT_SHIFT_PX, axis=1)
    buffer = io.BytesIO()
    Image.fromarray(pixels).save(buffer, format="JPEG", quality=90)
    return Image.open(io.BytesIO(buffer.getvalue()))


def standin_scene(seeds, textured: bool, subdivisions: int, texture: int, variant: int = 0) -> trimesh.Scene:
    """The demo houses of ``seeds`` tiled 2 x 2, each mesh subdivided, textured parts with ``texture`` px JPEGs
    (``enlarged_texture``'s ``variant``; flat in their mean colour when not ``textured``), baked Z-up."""
    from dataforge.synthetic import house_scene, make_house
    from dataforge.synthetic.meshes import Y_UP_TO_Z_UP

    scene = trimesh.Scene()
    for k, seed in enumerate(seeds):
        offset = np.array([k % 2, 0.0, k // 2]) * HOUSE_PITCH_M
        for name, mesh in house_scene(make_house(seed)).geometry.items():
            visual = mesh.visual
            image = getattr(getattr(visual, "material", None), "baseColorTexture", None)
            attributes = {}
            if image is not None:
                attributes["uv"] = visual.uv
            elif visual.kind == "vertex":
                attributes["color"] = visual.vertex_colors.astype(np.float64)
            vertices, faces = mesh.vertices + offset, mesh.faces
            for _ in range(subdivisions):
                vertices, faces, attributes = trimesh.remesh.subdivide(vertices, faces, vertex_attributes=attributes)
            part = trimesh.Trimesh(vertices, faces, process=False)
            if image is not None and textured:
                material = visual.material.copy()
                material.baseColorTexture = enlarged_texture(image, texture, variant)
                part.visual = trimesh.visual.TextureVisuals(uv=attributes["uv"], material=material)
            elif image is not None:
                mean = np.asarray(image.convert("RGB")).reshape(-1, 3).mean(axis=0)
                part.visual = trimesh.visual.TextureVisuals(material=trimesh.visual.material.PBRMaterial(
                    name=visual.material.name, baseColorFactor=(*np.round(mean).astype(int), 255),
                    metallicFactor=0.0, roughnessFactor=1.0))
            elif "color" in attributes:
                part.visual = trimesh.visual.ColorVisuals(part, vertex_colors=np.round(attributes["color"])
                                                          .astype(np.uint8))
            else:
                part.visual = visual.copy()
            part.apply_transform(Y_UP_TO_Z_UP)
            scene.add_geometry(part, geom_name=f"h{k}_{name}", node_name=f"h{k}_{name}")
    return scene


def write_standin(path: Path, seeds=HOUSE_SEEDS, textured: bool = True, subdivisions: int = 3, texture: int = 2048,
                  variant: int = 0) -> Path:
    """``standin_scene`` written to ``path`` (kept when it is there already)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    if not path.exists():
        temp = path.with_name(f".{path.name}.tmp")
        temp.write_bytes(standin_scene(seeds, textured, subdivisions, texture, variant).export(file_type="glb"))
        temp.rename(path)
    return path


def standin_poses(seeds=HOUSE_SEEDS) -> list:
    """A pose at the centre of every room of the tiled houses, each facing another way (Habitat frame)."""
    from dataforge.geometry import Pose
    from dataforge.synthetic import make_house

    poses = []
    for k, seed in enumerate(seeds):
        offset = np.array([k % 2, k // 2]) * HOUSE_PITCH_M
        for j, room in enumerate(make_house(seed).rooms):
            x, z = np.asarray(room.centre) + offset
            poses.append(Pose([float(x), 0.0, float(z)], 0.9 * j + k))
    return poses


# --- one worker -------------------------------------------------------------------------------------------------


def own_memory() -> dict:
    """This process's VmHWM and VmRSS (bytes, /proc/self/status) and PSS with its anonymous and file-backed
    parts (smaps_rollup)."""
    found = {}
    for line in Path("/proc/self/status").read_text().splitlines():
        key, _, value = line.partition(":")
        if key in ("VmHWM", "VmRSS"):
            found[key] = int(value.split()[0]) * 1024
    for line in Path("/proc/self/smaps_rollup").read_text().splitlines():
        key, _, value = line.partition(":")
        if key in ("Pss", "Pss_Anon", "Pss_File"):
            found[key] = int(value.split()[0]) * 1024
    return found


def run_worker(renderer: str, scenes: list[str], cubemaps: int) -> None:
    """Render ``cubemaps`` cubemaps in each scene in turn as a build's worker does; print one JSON line of what
    each scene left and cost, then wait for a line on stdin (the parent reads every worker's PSS meanwhile)."""
    from dataforge import worker
    from dataforge.panorama import cubemap_views
    from dataforge.planning import ShardPlan
    from dataforge.recipe import load_recipe

    recipe = load_recipe(Path(__file__).resolve().parents[1] / "recipes" / "demo.yaml").with_overrides(
        overrides={"renderer.name": renderer, "inputs.up_axis": "z"})
    report = []
    for index, path in enumerate(scenes):
        started = time.perf_counter()
        backend = worker._renderer(recipe, ShardPlan(index, "bench", Path(path).name, Path(path), [], 0))
        loaded = time.perf_counter() - started
        for pose in standin_poses()[:cubemaps]:
            backend.render(cubemap_views(pose, FACE, SENSOR_HEIGHT))
        report.append({"scene": Path(path).name, "setup_s": loaded, "seconds": time.perf_counter() - started,
                       **own_memory()})
    print(json.dumps(report), flush=True)
    sys.stdin.readline()


# --- the parent -------------------------------------------------------------------------------------------------


def measure(renderer: str, scenes: list[Path], workers: int, cubemaps: int, cache: Path) -> dict:
    """Start ``workers`` worker processes on ``scenes`` at once; their reports and the PSS of each read while all
    of them are alive."""
    env = {**os.environ, "DATAFORGE_SCENE_CACHE": str(cache)}
    command = [sys.executable, __file__, "--worker", renderer, "--cubemaps", str(cubemaps), *map(str, scenes)]
    children = [subprocess.Popen(command, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env)
                for _ in range(workers)]
    try:
        reports = [json.loads(child.stdout.readline()) for child in children]
        pss = [proportional_bytes(child.pid) for child in children]
    finally:
        for child in children:
            child.stdin.close()
        for child in children:
            if child.wait() != 0:
                raise RuntimeError(f"a {renderer} worker on {[s.name for s in scenes]} failed")
    return {"reports": reports, "pss": pss, "total_pss": sum(pss)}


def warm(scenes: list[Path], cache: Path) -> float:
    """Seconds for one process to decode ``scenes`` into the cache (instant when they are there already)."""
    code = ("import sys, time; from dataforge.scenes import get_scene, release_scenes; t = time.perf_counter()\n"
            "for p in sys.argv[1:]: get_scene(p, 'z'); release_scenes()\nprint(time.perf_counter() - t)")
    done = subprocess.run([sys.executable, "-c", code, *map(str, scenes)], capture_output=True, text=True, check=True,
                          env={**os.environ, "DATAFORGE_SCENE_CACHE": str(cache)})
    return float(done.stdout.split()[-1])


def texture_bytes(path: Path, cache: Path) -> tuple[int, int, int, int]:
    """(decoded texture bytes, their mip levels' bytes, textures, triangles) of a stand-in, from its entry."""
    os.environ["DATAFORGE_SCENE_CACHE"] = str(cache)
    from dataforge.scenes import get_scene, release_scenes

    scene = get_scene(path, "z")
    parts = [p for p in scene.parts if p.texture is not None]
    result = (sum(p.texture.nbytes for p in parts), sum(m.nbytes for p in parts for m in p.mip_levels or ()),
              len(parts), scene.triangle_count)
    del scene, parts
    release_scenes()
    return result


def prepare(root: Path, subdivisions: int, texture: int) -> dict:
    """The ``SCENES`` textured stand-ins and the untextured copy, written under ``root``."""
    paths = {k: write_standin(root / f"standin{k}" / f"standin{k}.glb", HOUSE_SEEDS, True, subdivisions, texture, k)
             for k in range(SCENES)}
    paths["flat"] = write_standin(root / "flat" / "flat.glb", HOUSE_SEEDS, False, subdivisions, texture)
    return paths


def scene_memory(root: Path, renderers, workers, gl_workers, cubemaps: int = 2, subdivisions: int = 3,
                 texture: int = 2048, cold: bool = True) -> dict:
    """Everything the table and the command line print, measured (see the module docstring)."""
    paths = prepare(root, subdivisions, texture)
    cache = root / "scene-cache"
    results = {"cold": None}
    if cold:
        empty = root / "cold-cache"
        shutil.rmtree(empty, ignore_errors=True)
        results["cold"] = {"decode_s": warm([paths[0]], empty), "warm_s": warm([paths[0]], empty)}
        shutil.rmtree(empty)
        results["cold"]["worker"] = measure("raycast", [paths[0]], 1, cubemaps, empty)["reports"][0][0]
        shutil.rmtree(empty)
    warm([paths[k] for k in range(SCENES)] + [paths["flat"]], cache)
    results["textures"], results["texture_px"] = texture_bytes(paths[0], cache), texture
    for renderer in renderers:
        counts = workers if renderer == "raycast" else gl_workers
        for kind in ("textured", "flat"):
            scene = paths[0] if kind == "textured" else paths["flat"]
            for n in counts:
                results[renderer, kind, n] = measure(renderer, [scene], n, cubemaps, cache)
        results[renderer, "moving"] = measure(renderer, [paths[k] for k in range(SCENES)], 1, cubemaps, cache)
    return results


def summary_lines(results: dict, renderers, workers, gl_workers) -> list[tuple[str, str, str, object]]:
    """(measurement, value, target, met: bool or None) rows of ``scene_memory``'s results."""
    tex, mips, count, triangles = results["textures"]
    one_copy = tex + mips
    rows = [(f"MP3D-size stand-in: {triangles:,} triangles, {count} textures of {results['texture_px']} px",
             f"decoded textures {tex / MIB:.0f} MiB + mip levels {mips / MIB:.0f} MiB = {one_copy / MIB:.0f} MiB",
             "", None)]
    cold = results.get("cold")
    if cold:
        worker = cold["worker"]
        rows.append(("  decoded-scene cache: first load (decode + write) vs a load from the warm cache",
                     f"{cold['decode_s']:.1f} s vs {cold['warm_s']:.2f} s; a raycast worker decoding into an empty "
                     f"cache: VmHWM {worker['VmHWM'] / GIB:.2f} GiB", "", None))
    for renderer in renderers:
        counts = workers if renderer == "raycast" else gl_workers
        for n in counts:
            textured, flat = results[renderer, "textured", n], results[renderer, "flat", n]
            hwm = max(r[0]["VmHWM"] for r in textured["reports"])
            excess = textured["total_pss"] - flat["total_pss"]
            goal = flat["total_pss"] + 1.2 * one_copy
            rows.append((f"  {renderer}, {n} worker{'s' * (n > 1)} on one scene: per worker VmHWM / PSS; machine PSS "
                         f"(untextured copy)", f"{hwm / GIB:.2f} / {textured['total_pss'] / n / GIB:.2f} GiB; "
                         f"{textured['total_pss'] / GIB:.2f} GiB ({flat['total_pss'] / GIB:.2f}): textures add "
                         f"{excess / one_copy:.2f}x one copy",
                         "<= untextured + 1.2x one copy", textured["total_pss"] <= goal))
        moving = results[renderer, "moving"]["reports"][0]
        first, last = moving[0]["VmHWM"], moving[-1]["VmHWM"]
        rows.append((f"  {renderer}, one worker visiting 4 scenes: VmHWM after the first / after all 4; PSS after "
                     f"each", f"{first / GIB:.2f} / {last / GIB:.2f} GiB ({last / first:.2f}x); "
                     + ", ".join(f"{r['Pss'] / GIB:.2f}" for r in moving) + " GiB", "<= 1.2x", last <= 1.2 * first))
    return rows


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--worker", help=argparse.SUPPRESS)
    parser.add_argument("scenes", nargs="*", help=argparse.SUPPRESS)
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2, 4], help="raycast worker counts")
    parser.add_argument("--gl-workers", type=int, nargs="+", default=[1, 2], help="gl worker counts")
    parser.add_argument("--renderers", nargs="+", default=["raycast", "gl"])
    parser.add_argument("--cubemaps", type=int, default=2, help="224 px cubemaps each worker renders per scene")
    parser.add_argument("--subdivisions", type=int, default=3)
    parser.add_argument("--texture", type=int, default=2048, help="texture edge, px")
    parser.add_argument("--keep", action="store_true", help="keep the stand-ins and the cache")
    parser.add_argument("--dir", type=Path, help="write the stand-ins and the cache here and keep them (a later "
                                                 "run reuses them) instead of in a temporary folder")
    args = parser.parse_args()
    if args.worker:
        run_worker(args.worker, args.scenes, args.cubemaps)
        return
    started = time.perf_counter()
    with (nullcontext(args.dir) if args.dir else bench_dir("scene-memory", keep=args.keep)) as root:
        results = scene_memory(root, args.renderers, args.workers, args.gl_workers, args.cubemaps,
                               args.subdivisions, args.texture)
    for measurement, value, target, met in summary_lines(results, args.renderers, args.workers, args.gl_workers):
        verdict = "" if met is None else f"  [{target}: {'yes' if met else 'NO'}]"
        print(f"{measurement}: {value}{verdict}")
    print(f"({time.perf_counter() - started:.0f} s)")


if __name__ == "__main__":
    main()
