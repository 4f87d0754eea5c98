"""Build throughput on the demo house: samples/s, time per stage, the floor, and worker scaling.

    python benchmarks/bench_build.py [--face 224] [--limit 8] [--workers 1 2] [--executor local]

Each build runs in a fresh child process (``dataforge.builder.build``, no progress bar) on a recipe derived
from recipes/demo.yaml; samples/s is the build's own wall time (planning included, interpreter start and
imports not). The floor is the same poses rendered and encoded in a tight loop without the builder: the
panorama faces in one render call per pose, each face's RGB and colour-mapped depth encoded once.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path

import yaml

from memory_sampler import TreeSampler

from dataforge import depth as depth_codec
from dataforge.inputs import resolve_inputs
from dataforge.planning import plan_build
from dataforge.geometry import Camera, agent_view
from dataforge.images import encode_image
from dataforge.panorama import render_cubemap
from dataforge.recipe import load_recipe
from dataforge.render import create_renderer
from dataforge.samples import depth_encoding, episode_steps
from dataforge.scenes import get_scene

DEMO_RECIPE = Path(__file__).resolve().parents[1] / "recipes" / "demo.yaml"
FULL_FACE = 224
_DEFAULTS = load_recipe(DEMO_RECIPE).output
DEFAULT_SHARD_BYTES, DEFAULT_ROW_GROUP_BYTES = _DEFAULTS.shard_bytes, _DEFAULTS.row_group_bytes

# Runs one build and prints its summary as JSON; with floor, the floor of the same poses is measured right
# after, under the same machine load. With ray_workers, Ray is started first and each of its workers imports
# dataforge and the renderer (timed apart): a local build's timer starts with those imports done too (the
# child imports them, and forked workers inherit them), so both executors' timers hold only the build.
BUILT = "built"  # the child's line once its build is done (before the floor, which is not sampled)
_CHILD = r"""
import json, sys, time
args = json.loads(sys.argv[1])
sys.path.insert(0, args["benchmarks"])
ray_start = warmed = None
if args["ray_workers"]:
    from bench_build import start_ray
    ray_start, warmed = start_ray(args["ray_workers"], args["recipe"])
from dataforge.builder import build
cpu = time.process_time()
s = build(args["recipe"], out=args["out"], limit=args["limit"], workers=args["workers"],
          executor=args["executor"], overwrite=True, progress=False)
cpu = time.process_time() - cpu
floor = None
if args["floor"]:
    from bench_build import BUILT, floor_seconds
    print(BUILT, flush=True)
    sys.stdin.readline()  # the parent has stopped sampling this process: the floor is not the build's
    floor = floor_seconds(args["recipe"], args["limit"])
print(json.dumps({"samples": s.samples, "episodes": s.episodes, "shards": s.shards, "seconds": s.seconds,
                  "cpu_seconds": cpu, "timings": s.timings, "content_hash": s.content_hash,
                  "ray_start_seconds": ray_start, "ray_workers_warmed": warmed, "floor": floor}))
"""


def start_ray(workers: int, recipe_path) -> tuple[dict, int]:
    """Start a local Ray with ``workers`` CPUs and have each worker import what a shard task imports; returns
    the seconds of both steps ({"start", "warm_up"}) and the number of distinct workers warmed."""
    import ray

    from dataforge.executors.ray_cluster import connect

    def import_shard_modules(renderer: str) -> int:
        """In a Ray worker: import the builder and the renderer backend, as a forked local worker inherits
        them. (Nested, so that Ray ships it by value: workers cannot import this benchmark module.)"""
        from dataforge.worker import shard_work  # noqa: F401
        from dataforge.render import renderer_factory

        renderer_factory(renderer)
        return os.getpid()

    started = time.perf_counter()
    connect(None, workers)
    connected = time.perf_counter()
    warm_up = ray.remote(num_cpus=1)(import_shard_modules)
    renderer = load_recipe(recipe_path).renderer.name
    pids = ray.get([warm_up.remote(renderer) for _ in range(workers)])
    return {"start": connected - started, "warm_up": time.perf_counter() - connected}, len(set(pids))


@contextmanager
def bench_dir(name: str, keep: bool = False):
    """A fresh folder for benchmark files under $DATAFORGE_BENCH_DIR (default: the system temp folder),
    removed on exit unless ``keep`` (then its path is printed on stderr)."""
    parent = Path(os.environ.get("DATAFORGE_BENCH_DIR") or tempfile.gettempdir())
    parent.mkdir(parents=True, exist_ok=True)
    root = Path(tempfile.mkdtemp(prefix=f"dataforge-bench-{name}-", dir=parent))
    try:
        yield root
    finally:
        if keep:
            print(f"benchmark files kept in {root}", file=sys.stderr)
        else:
            shutil.rmtree(root, ignore_errors=True)


def write_recipe(path: Path, *, face: int, out: Path, episodes: int = 24, shard_bytes: int | str | None = None,
                 row_group_bytes: int | str | None = None, workers: int = 1, renderer: str = "raycast") -> Path:
    """recipes/demo.yaml with ``face`` px panorama faces and camera, ``episodes`` demo episodes, the given
    output sizes and workers (None keeps the demo's) and ``renderer``, written to ``path``."""
    recipe = yaml.safe_load(DEMO_RECIPE.read_text())
    recipe["inputs"]["synthetic"]["episodes"] = episodes
    recipe["panorama"]["face_size"] = face
    recipe["camera"].update(width=face, height=face)
    recipe["output"]["dir"] = str(out)
    for key, size in (("shard_bytes", shard_bytes), ("row_group_bytes", row_group_bytes)):
        if size is not None:
            recipe["output"][key] = size
    recipe.update(workers=workers, progress=False)
    recipe["renderer"] = {**recipe.get("renderer", {}), "name": renderer}
    path.write_text(yaml.safe_dump(recipe, sort_keys=False))
    return path


def prepare_inputs(recipe_path: Path) -> None:
    """Generate (once, into the cache) the demo bundle a recipe reads, so that no timed build pays for it."""
    resolve_inputs(load_recipe(recipe_path))


def build_in_child(recipe: Path, out: Path, *, limit: int | None = None, workers: int | None = None,
                   executor: str | None = None, ray_workers: int | None = None, floor: bool = False):
    """Build ``recipe`` into ``out`` in a child process; returns (its summary dict, PeakMemory of its process
    tree while it built). ``ray_workers``: start a local Ray with that many CPUs before the (timed) build.
    ``floor``: then measure ``floor_seconds`` (summary["floor"]), after the sampling has stopped, so that the
    peak and the cores used are the build's alone; "cpu_seconds" is the build's CPU time in the child process
    itself, all of it with one worker (the inline executor)."""
    args = dict(recipe=str(recipe), out=str(out), limit=limit, workers=workers, executor=executor,
                ray_workers=ray_workers, floor=floor, benchmarks=str(Path(__file__).parent))
    started, machine_busy = time.perf_counter(), machine_busy_seconds()
    child = subprocess.Popen([sys.executable, "-c", _CHILD, json.dumps(args)], stdin=subprocess.PIPE,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    with TreeSampler(child.pid) as sampler:
        if floor:  # sampled until the child says its build is done; it waits for the go before the floor
            next((line for line in child.stdout if line.strip() == BUILT), None)
        else:
            stdout, stderr = child.communicate()
        wall, busy = time.perf_counter() - started, machine_busy_seconds() - machine_busy
    if floor:
        stdout, stderr = child.communicate("go\n")
    if child.returncode:
        raise RuntimeError(f"benchmark build of {recipe} failed:\n{stderr}")
    summary = json.loads(stdout.strip().splitlines()[-1])
    own = sampler.peak.cpu_seconds / wall
    summary["cores_used"] = {"build": own, "others": max(0.0, busy / wall - own)}
    return summary, sampler.peak


def machine_busy_seconds() -> float:
    """CPU seconds all processes on this machine have run since boot (Linux /proc/stat)."""
    fields = [int(x) for x in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]]
    idle = fields[3] + fields[4]  # idle, iowait
    return (sum(fields[:8]) - idle) / os.sysconf("SC_CLK_TCK")


def steps_bytes_per_row(out: Path) -> float:
    """Encoded bytes per row of a built dataset's steps table, from its manifest."""
    manifest = json.loads((out / "meta" / "manifest.json").read_text())
    files = [shard["files"]["steps"] for shard in manifest["shards"]]
    return sum(f["bytes"] for f in files) / sum(f["rows"] for f in files)


def floor_seconds(recipe_path: Path, limit: int | None = None) -> dict:
    """Seconds to render and to encode the build's poses directly: {"render", "encode"} wall time, "cpu" (CPU
    time of both), and "poses"."""
    recipe = load_recipe(recipe_path).with_overrides(limit=limit)
    plans = plan_build(recipe).shards
    pano, cam = recipe.panorama, recipe.camera
    camera = Camera(cam.width, cam.height, cam.hfov_deg)
    mono_is_front_face = camera == Camera(pano.face_size, pano.face_size, 90.0)
    encoding = depth_encoding(recipe)
    images = recipe.images
    rgb_quality = None if images.codec == "png" else images.quality
    depth_quality = None if images.depth_codec == "png" else images.quality
    render = encode = cpu = 0.0
    poses = 0
    for plan in plans:
        scene = get_scene(plan.scene_path, recipe.inputs.up_axis)
        renderer = create_renderer(recipe.renderer.name, scene, **recipe.renderer.settings)
        for episode in plan.episodes:
            for step in episode_steps(episode, recipe):
                started, cpu_started = time.perf_counter(), time.process_time()
                rgb, depth = render_cubemap(renderer, step.pose, pano.face_size, cam.sensor_height_m)
                mono = None if mono_is_front_face else \
                    renderer.render([agent_view(step.pose, camera, cam.sensor_height_m)])[0][0]
                rendered = time.perf_counter()
                for face in rgb if mono is None else [*rgb, mono]:
                    encode_image(face, images.codec, rgb_quality)
                for face in depth:
                    encode_image(depth_codec.encode_rgb(face, encoding), images.depth_codec, depth_quality)
                    if recipe.depth.raw_mm:
                        encode_image(depth_codec.encode_mm(face), "png")
                render += rendered - started
                encode += time.perf_counter() - rendered
                cpu += time.process_time() - cpu_started
                poses += 1
        renderer.close()
    return {"render": render, "encode": encode, "cpu": cpu, "poses": poses}


def per_sample_ms(summary: dict) -> dict:
    """Milliseconds per sample: each stage (summed over workers), and the rest of the build's wall time."""
    samples = summary["samples"]
    stages = {name: 1e3 * secs / samples for name, secs in summary["timings"].items()}
    stages["other"] = max(0.0, 1e3 * summary["seconds"] / samples - sum(stages.values()))
    return stages


def throughput(face: int, limit: int, workers_list, root: Path, *, executor: str = "local",
               shard_bytes: int | str | None = None, episodes: int = 24, floor: bool = False,
               repeats: int = 1, renderer: str = "raycast") -> dict:
    """{workers: (summary, PeakMemory)} of building the first ``limit`` demo episodes at ``face`` px; with
    the Ray executor, Ray is started and its workers warmed before each build (timed apart, in the summary).
    ``floor``: measure the floor after the first one-worker build.

    ``repeats`` > 1 runs the worker counts that many times in alternating order (1 2 2 1 ...) and keeps each
    count's fastest build, its summary listing every run's seconds ("runs"): a shared machine's speed drifts
    by tens of percent over a minute, and a ratio of single runs measures the drift as much as the build.
    """
    root.mkdir(parents=True, exist_ok=True)
    recipe = write_recipe(root / f"{executor}-{face}-{renderer}.yaml", face=face, episodes=episodes,
                          out=root / "unused", shard_bytes=shard_bytes, renderer=renderer)
    prepare_inputs(recipe)
    runs: dict[int, list] = {workers: [] for workers in workers_list}
    for repeat in range(repeats):
        for workers in workers_list if repeat % 2 == 0 else reversed(workers_list):
            runs[workers].append(build_in_child(
                recipe, root / (f"{executor}-{face}-{workers}" + ("" if renderer == "raycast" else f"-{renderer}")),
                limit=limit, workers=workers, executor=executor,
                ray_workers=workers if executor == "ray" else None,
                floor=floor and repeat == 0 and workers == 1 and executor == "local"))
    hashes = {summary["content_hash"] for done in runs.values() for summary, _ in done}
    if len(hashes) != 1:
        raise RuntimeError(f"builds with different workers gave different datasets: {hashes}")
    results = {}
    for workers, done in runs.items():
        summary, peak = min(done, key=lambda run: run[0]["seconds"])
        # The floor is compared with the build it was measured after, under the same machine load.
        floor_run = next((s for s, _ in done if s["floor"]), None)
        summary = dict(summary, runs=[s["seconds"] for s, _ in done],
                       floor=floor_run and dict(floor_run["floor"], build_seconds=floor_run["seconds"],
                                                build_cpu_seconds=floor_run["cpu_seconds"]))
        results[workers] = (summary, peak)
    return results


def ray_start_text(summary: dict) -> str:
    """How long the Ray start before a build took ("" for a local build)."""
    start = summary["ray_start_seconds"]
    if not start:
        return ""
    return (f"Ray start {start['start']:.1f} s + worker warm-up {start['warm_up']:.1f} s "
            f"({summary['ray_workers_warmed']} workers)")


def run_seconds(summary: dict) -> str:
    """The build's wall time; when it is the fastest of several runs, every run's."""
    runs = summary.get("runs", [summary["seconds"]])
    if len(runs) == 1:
        return f"{summary['seconds']:.1f} s"
    return f"{summary['seconds']:.1f} s, fastest of " + ", ".join(f"{r:.1f}" for r in runs)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--face", type=int, default=FULL_FACE, help="panorama face and camera size, pixels")
    parser.add_argument("--limit", type=int, default=8, help="demo episodes to build")
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--executor", choices=["local", "ray"], default="local")
    parser.add_argument("--renderer", default="raycast", help="renderer.name of the builds (raycast, gl, ...)")
    parser.add_argument("--shard-bytes", default="16MB", help="shard size; the default gives ~1 episode a "
                                                              "shard at 224 px, so that workers share the work")
    parser.add_argument("--repeat", type=int, default=1, help="runs of each worker count, in alternating "
                                                               "order; the fastest is reported")
    parser.add_argument("--floor", action="store_true", help="also time the floor (render + encode only) after "
                                                             "the one-worker build")
    args = parser.parse_args()
    if args.floor and 1 not in args.workers:
        parser.error("--floor needs a one-worker build (--workers 1 ...)")
    with bench_dir("build") as root:
        results = throughput(args.face, args.limit, args.workers, root, executor=args.executor,
                             shard_bytes=args.shard_bytes, floor=args.floor, repeats=args.repeat,
                             renderer=args.renderer)
    base = None
    for workers, (summary, peak) in results.items():
        rate = summary["samples"] / summary["seconds"]
        base = base or rate
        stages = ", ".join(f"{k} {v:.1f}" for k, v in per_sample_ms(summary).items())
        ray = ray_start_text(summary)
        ray = f", {ray}" if ray else ""
        cores = summary["cores_used"]
        print(f"{args.face} px {args.executor} {workers} workers: {summary['samples']} samples, "
              f"{summary['shards']} shards in {run_seconds(summary)} = {rate:.1f} samples/s "
              f"(x{rate / base:.2f}){ray}; ms/sample: {stages}; peak PSS {peak.tree_pss / 2**20:.0f} MiB; "
              f"cores busy: this build {cores['build']:.1f}, other processes {cores['others']:.1f}")
    if args.floor:
        summary = results[1][0]
        floor = summary["floor"]
        print(f"floor over {floor['poses']} poses: render {floor['render']:.1f} s + encode {floor['encode']:.1f} s;"
              f" 1-worker build / floor = {floor['build_seconds'] / (floor['render'] + floor['encode']):.2f} (wall), "
              f"{floor['build_cpu_seconds'] / floor['cpu']:.2f} (CPU)")


if __name__ == "__main__":
    main()
