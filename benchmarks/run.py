"""The dataforge benchmark suite: one table of build speed, scaling, memory, renderers and panoramas.

    python benchmarks/run.py            # about 10 minutes on 2 cores
    python benchmarks/run.py --quick    # about 3 minutes, smaller builds; speed targets not judged

Builds run the demo house (recipes/demo.yaml at the sizes each row names) in fresh child processes (see
bench_build.py); progress goes to stderr, the table to stdout. Each speed row says how many cores the build
and every other process kept busy: with other work on the machine, speed and scaling figures mean little, and
a missed target reads "busy" instead of NO. The 224 px builds run several times per worker count (local 3, Ray
2), in alternating order, and the fastest run counts (the row lists all): this machine's speed drifts by tens
of percent over a minute, which single runs would report as scaling. Just before each speed-up, the machine's
own 2 vs 1 process speed-up on a fixed numpy load is measured (bench_machine.py): no build can scale better
than that. Files go to a temporary folder (under $DATAFORGE_BENCH_DIR if set), removed at the end unless
--keep.
"""
from __future__ import annotations

import argparse
import importlib.util
import os
import platform
import sys
import time
from dataclasses import dataclass

import numpy as np

from bench_build import (DEMO_RECIPE, FULL_FACE, bench_dir, per_sample_ms, ray_start_text, run_seconds,
                         steps_bytes_per_row, throughput)
from bench_machine import parallel_speedups, summary_text
from bench_memory import memory_growth

GIB, MIB = 2 ** 30, 2 ** 20
BUSY_CORES = 0.25  # other processes' load above which speed verdicts are withheld
# Estimated bytes of one demo episode: about 15 MB at 224 px, 60 MB at 448 px.
ONE_EPISODE_SHARDS = {224: "16MB", 448: "64MB"}


@dataclass(frozen=True)
class Sizes:
    limit_224: int       # episodes at 224 px, one a shard: local 1 and 2 workers, floor
    memory_limit: int    # episodes of the 224 px 2-worker memory build: two shards of ...
    memory_shard: str    # ... this size, each one row group of about the default 100 MB
    limit_448: int       # episodes at 448 px, one a shard, one worker, and the floor
    ray_limit: int       # episodes at 224 px, one a shard: Ray 1 and 2 workers
    local_repeats: int   # runs of each 224 px worker count, alternating (1 2 2 1 ...); the fastest counts
    ray_repeats: int     # the same for the Ray builds
    machine_pairs: int   # 1 vs 2 process measurements of the machine itself before each speed-up
    memory_episodes: tuple[int, int]
    memory_face: int
    render_repeat: int
    panorama_repeat: int


FULL = Sizes(limit_224=10, memory_limit=16, memory_shard="120MB", limit_448=4, ray_limit=10,
             local_repeats=3, ray_repeats=2, machine_pairs=3,
             memory_episodes=(100, 1000), memory_face=16, render_repeat=3, panorama_repeat=10)
QUICK = Sizes(limit_224=4, memory_limit=4, memory_shard="30MB", limit_448=1, ray_limit=4,
              local_repeats=1, ray_repeats=1, machine_pairs=1,
              memory_episodes=(30, 300), memory_face=16, render_repeat=1, panorama_repeat=3)


class Table:
    """Rows of (measurement, value, target, verdict), echoed to stderr as they come."""

    def __init__(self, judge_speed: bool = True):
        self.rows: list[tuple[str, str, str, str]] = []
        self.started = time.perf_counter()
        self.judge_speed = judge_speed

    def speed_verdict(self, ok: bool, *summaries) -> bool | str:
        """``ok``; a miss while other processes loaded the machine during any of the builds reads "busy"; with
        --quick no speed is judged: its builds last seconds, which start-up costs dominate."""
        if not self.judge_speed:
            return "not judged (--quick)"
        busy = any(s["cores_used"]["others"] > BUSY_CORES for s in summaries)
        return "busy" if busy and not ok else ok

    def add(self, measurement: str, value: str, target: str = "", verdict: bool | str | None = None) -> None:
        if isinstance(verdict, bool):
            verdict = "yes" if verdict else "NO"
        self.rows.append((measurement, value, target, verdict or ""))
        print(f"[{time.perf_counter() - self.started:4.0f} s] {measurement}: {value}", file=sys.stderr, flush=True)

    def print(self) -> None:
        header = ("measurement", "value", "target", "met")
        widths = [max(len(row[i]) for row in [header, *self.rows]) for i in range(4)]
        line = "  ".join("{:<%d}" % w for w in widths)
        print(line.format(*header))
        print(line.format(*("-" * w for w in widths)))
        for row in self.rows:
            print(line.format(*row).rstrip())


def rate(summary: dict) -> float:
    return summary["samples"] / summary["seconds"]


def cores(summary: dict) -> str:
    used = summary["cores_used"]
    return f"cores busy: build {used['build']:.1f}, others {used['others']:.1f}"


def local_builds(table: Table, face: int, limit: int, workers_list, root, repeats: int = 1) -> dict:
    """Local builds at ``face`` px (one episode a shard) with each number of workers (the fastest of
    ``repeats`` runs), the stage breakdown and the floor of the first one-worker build."""
    results = throughput(face, limit, workers_list, root, shard_bytes=ONE_EPISODE_SHARDS[face], floor=True,
                         repeats=repeats)
    one = results[1][0]
    where = f"{face} px, {one['episodes']} episodes"
    for workers, (summary, _) in results.items():
        target, verdict = ("", None)
        if face == FULL_FACE and workers == 2:
            target, verdict = ">= 30", table.speed_verdict(rate(summary) >= 30, summary)
        table.add(f"{where}: samples/s, {workers} worker{'s' * (workers > 1)}",
                  f"{rate(summary):.1f} ({run_seconds(summary)}; {cores(summary)})", target, verdict)
    stages = per_sample_ms(one)
    table.add(f"{where}: ms/sample render / encode / write / other",
              " / ".join(f"{stages[k]:.1f}" for k in ("render", "encode", "write", "other")))
    floor = one["floor"]
    table.add(f"{where}: floor ms/sample render / encode",
              f"{1e3 * floor['render'] / floor['poses']:.1f} / {1e3 * floor['encode'] / floor['poses']:.1f}")
    wall = floor["build_seconds"] / (floor["render"] + floor["encode"])
    cpu = floor["build_cpu_seconds"] / floor["cpu"]
    table.add(f"{where}: build / floor, 1 worker, wall (CPU)", f"{wall:.2f} ({cpu:.2f})", "<= 1.3",
              table.speed_verdict(wall <= 1.3 and cpu <= 1.3, one))
    return results


def speedup(table: Table, label: str, results: dict, machine: list[float]) -> None:
    """The 2 vs 1 workers row; ``machine``: the machine's own 2 vs 1 process speed-ups measured just before."""
    (one, _), (two, _) = results[1], results[2]
    gain = rate(two) / rate(one)
    table.add(f"{label}: 2 vs 1 workers speed-up", f"{gain:.2f}x ({rate(one):.1f} -> {rate(two):.1f} samples/s; "
              f"{run_seconds(one)} -> {run_seconds(two)}; 2 workers {cores(two)}; the machine itself just "
              f"before: {summary_text(machine)})", ">= 1.7x", table.speed_verdict(gain >= 1.7, one, two))


def shipped_demo_balance(table: Table) -> None:
    """The most that 2 workers can gain on recipes/demo.yaml as shipped: a shard is the unit of work."""
    from dataforge.planning import plan_build
    from dataforge.recipe import load_recipe

    sizes = sorted((plan.num_steps for plan in plan_build(load_recipe(DEMO_RECIPE)).shards), reverse=True)
    loads = [0, 0]
    for size in sizes:  # largest first, each to the less loaded worker
        loads[loads.index(min(loads))] += size
    table.add("recipes/demo.yaml as shipped: 2-worker speed-up bound by its shards",
              f"{sum(sizes) / max(loads):.2f}x ({len(sizes)} shards of {', '.join(map(str, sizes))} samples)")


def peak(table: Table, label: str, memory, target: bool = True) -> None:
    table.add(f"{label}: peak memory", f"PSS {memory.tree_pss / GIB:.2f} GiB, RSS {memory.tree_rss / GIB:.2f} "
              f"GiB, largest process {memory.process_rss / GIB:.2f} GiB ({memory.processes} processes)",
              "<= 1.5 GB" if target else "", memory.tree_pss <= 1.5e9 if target else None)


def memory_build(table: Table, sizes: Sizes, root) -> None:
    """Peak memory of a 2-worker build at 224 px whose two shards each fill a row group of nearly the default
    100 MB (the speed builds' one-episode shards hold only 10 MB row groups)."""
    summary, memory = throughput(FULL_FACE, sizes.memory_limit, (2,), root, shard_bytes=sizes.memory_shard)[2]
    out = root / f"local-{FULL_FACE}-2"
    row_group = summary["samples"] / summary["shards"] * steps_bytes_per_row(out)
    peak(table, f"{FULL_FACE} px, 2 workers, {summary['shards']} shards of one {row_group / 1e6:.0f} MB row group",
         memory)


def memory_growth_rows(table: Table, sizes: Sizes, root, full_bytes_per_row: float) -> None:
    few, many = sizes.memory_episodes
    results, (shard_bytes, row_group_bytes) = memory_growth(sizes.memory_episodes, sizes.memory_face, 2, root,
                                                            full_bytes_per_row)
    (s_few, m_few), (s_many, m_many) = results[few], results[many]
    growth = m_many.tree_pss / m_few.tree_pss - 1
    table.add(f"{few} vs {many} episodes, 2 workers, {sizes.memory_face} px (shards {shard_bytes / 1e6:.1f} MB, "
              f"row groups {row_group_bytes / 1e6:.1f} MB: as many rows as the 224 px defaults): peak PSS",
              f"{m_few.tree_pss / MIB:.0f} vs {m_many.tree_pss / MIB:.0f} MiB ({100 * growth:+.1f} %; "
              f"{s_few['shards']} vs {s_many['shards']} shards)", "within 10 %", abs(growth) <= 0.10)
    growth = m_many.process_rss / m_few.process_rss - 1
    table.add(f"{few} vs {many} episodes: largest process RSS",
              f"{m_few.process_rss / MIB:.0f} vs {m_many.process_rss / MIB:.0f} MiB ({100 * growth:+.1f} %)")


def ray_rows(table: Table, sizes: Sizes, root) -> None:
    if importlib.util.find_spec("ray") is None:
        table.add("Ray executor", "skipped: Ray is not installed (pip install 'vln-dataforge[ray]')")
        return
    machine = parallel_speedups(sizes.machine_pairs)
    results = throughput(FULL_FACE, sizes.ray_limit, (1, 2), root, executor="ray",
                         shard_bytes=ONE_EPISODE_SHARDS[FULL_FACE], repeats=sizes.ray_repeats)
    speedup(table, f"Ray, {FULL_FACE} px, {sizes.ray_limit} episodes (Ray started, workers warmed beforehand)",
            results, machine)
    for workers in (1, 2):
        table.add(f"Ray before the {workers}-worker build, timed apart", ray_start_text(results[workers][0]))
    peak(table, "Ray, 2 workers, Ray's own processes included", results[2][1], target=False)


GL_RATIO_TARGET = 2.0  # gl's build samples/s over raycast's, 224 px, 2 workers, demo house


def gl_build_rows(table: Table, sizes: Sizes, root, raycast: dict) -> None:
    """The 224 px local builds again with renderer.name: gl, and their throughput over raycast's; the machine's
    own 2 vs 1 process speed-up is measured again just before them, for their speed-up row."""
    machine = parallel_speedups(sizes.machine_pairs)
    results = throughput(FULL_FACE, sizes.limit_224, (1, 2), root, shard_bytes=ONE_EPISODE_SHARDS[FULL_FACE],
                         repeats=sizes.local_repeats, renderer="gl")
    for workers, (summary, _) in results.items():
        ray_summary = raycast[workers][0]
        ratio = rate(summary) / rate(ray_summary)
        target, verdict = ("", None)
        if workers == 2:
            target = f">= {GL_RATIO_TARGET:.0f}x raycast"
            verdict = table.speed_verdict(ratio >= GL_RATIO_TARGET, summary, ray_summary)
        stages = per_sample_ms(summary)
        table.add(f"gl, {FULL_FACE} px, {summary['episodes']} episodes: samples/s, {workers} worker"
                  f"{'s' * (workers > 1)}", f"{rate(summary):.1f} = {ratio:.2f}x raycast's {rate(ray_summary):.1f} "
                  f"({run_seconds(summary)}; ms/sample render {stages['render']:.1f}, encode {stages['encode']:.1f};"
                  f" {cores(summary)})", target, verdict)
    speedup(table, f"gl, local, {FULL_FACE} px, {sizes.limit_224} episodes", results, machine)


def renderer_rows(table: Table, repeat: int) -> None:
    from bench_render import SENSOR_HEIGHT, demo_house, median_ms

    from dataforge.panorama import cubemap_views
    from dataforge.render import create_renderer

    scene, poses = demo_house()
    cubemaps = [cubemap_views(pose, FULL_FACE, SENSOR_HEIGHT) for pose in poses] * repeat
    ms = {}
    for name, backend, settings in (("raycast", "raycast", {}), ("no LOD", "raycast", {"texture_lod": False}),
                                    ("pybullet", "pybullet", {}), ("gl", "gl", {})):
        renderer = create_renderer(backend, scene, **settings)
        ms[name] = (median_ms(renderer.render, [[views[1]] for views in cubemaps]),
                    median_ms(renderer.render, cubemaps))
        renderer.close()
    backends = ("raycast", "pybullet", "gl")
    table.add(f"raycast vs pybullet vs gl, ms per {FULL_FACE}x{FULL_FACE} view alone (demo house, 1 thread)",
              " vs ".join(f"{ms[b][0]:.1f}" for b in backends))
    table.add(f"raycast vs pybullet vs gl, ms per 4-face {FULL_FACE} px cubemap (demo house, 1 thread)",
              " vs ".join(f"{ms[b][1]:.1f}" for b in backends))
    table.add(f"raycast texture level of detail, ms per 4-face {FULL_FACE} px cubemap: on vs off",
              f"{ms['raycast'][1]:.1f} vs {ms['no LOD'][1]:.1f}")

SCALE_SUBDIVISIONS = (3, 4, 5, 6)  # 20 rooms of 12 * 4**n triangles: 15 K to 983 K (MP3D size)


def scale_rows(table: Table) -> None:
    """ms per 224 px cubemap of raycast and gl from the demo size to Matterport3D size, and the crossover."""
    from bench_scale import crossover

    rows = crossover(("raycast", "gl"), SCALE_SUBDIVISIONS)
    for triangles, results in rows:
        ray, gl = results["raycast"], results["gl"]
        table.add(f"rooms scene (bench_scale.py), {triangles:,} triangles: raycast vs gl ms per {FULL_FACE} px "
                  f"cubemap", f"{ray['ms']:.1f} vs {gl['ms']:.1f} (CPU {ray['cpu_ms']:.1f} vs {gl['cpu_ms']:.1f}; "
                  f"set-up {ray['setup_s'] + ray['first_s']:.1f} vs {gl['setup_s'] + gl['first_s']:.1f} s)")
    slower = [triangles for triangles, r in rows if r["gl"]["cpu_ms"] > r["raycast"]["cpu_ms"]]
    table.add("gl slower than raycast (CPU per cubemap) from", f"{min(slower):,} triangles" if slower else
              f"never up to {rows[-1][0]:,} triangles (closed rooms: occlusion culling's best case)")


def panorama_rows(table: Table, repeat: int) -> None:
    import py360convert
    from bench_panorama import PY360_KEYS, median_ms, synthetic_equirect

    from dataforge.panorama import CUBE_FACES, equirect_to_faces

    rgb, distance = synthetic_equirect(1024, 2048)
    face = 512
    ours_ms = median_ms(lambda: equirect_to_faces(rgb, face, CUBE_FACES), repeat)
    ref_ms = median_ms(lambda: py360convert.e2c(rgb, face, cube_format="dict"), repeat)
    ours, ref = equirect_to_faces(rgb, face, CUBE_FACES), py360convert.e2c(rgb, face, cube_format="dict")
    diff = np.stack([np.abs(ours[i].astype(int) - ref[PY360_KEYS[n]]) for i, n in enumerate(CUBE_FACES)])
    ours_d = equirect_to_faces(distance, face, CUBE_FACES, interpolation="linear")
    ref_d = py360convert.e2c(distance, face, cube_format="dict")
    rel = max(float(np.max(np.abs(ours_d[i] / ref_d[PY360_KEYS[n]] - 1))) for i, n in enumerate(CUBE_FACES))
    table.add("equirect 1024x2048 -> 6 faces of 512 px, bilinear: ours vs py360convert.e2c",
              f"{ours_ms:.1f} vs {ref_ms:.1f} ms ({ref_ms / ours_ms:.1f}x faster)")
    # The two sample face pixels up to half a pixel apart at the face edges: a smooth field agrees within 1 %,
    # colours within 1 level on average (the test pattern's sharp edges differ more, locally).
    table.add("  same faces: RGB |ours - py360| mean / 99th pct / max; smooth range max rel. diff",
              f"{diff.mean():.2f} / {np.percentile(diff, 99):.0f} / {diff.max()} levels; {rel:.1e}",
              "mean <= 1 level, <= 1 %", bool(diff.mean() <= 1.0 and rel <= 0.01))


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="smaller builds, about 3 minutes; speed targets are not judged")
    parser.add_argument("--keep", action="store_true", help="keep the built datasets and print their folder")
    args = parser.parse_args()
    sizes = QUICK if args.quick else FULL
    table = Table(judge_speed=not args.quick)
    try:
        with bench_dir("run", keep=args.keep) as root:
            run_all(table, sizes, root)
    finally:  # what was measured, even when a part failed
        import moderngl
        import open3d

        from dataforge.render import check_renderer

        print(f"dataforge benchmarks{' --quick' if args.quick else ''}: {os.cpu_count()} CPUs, Python "
              f"{platform.python_version()}, open3d {open3d.__version__}, moderngl {moderngl.__version__}; "
              f"gl device: {gl_device_text(check_renderer)}; "
              f"{time.perf_counter() - table.started:.0f} s")
        table.print()


def gl_device_text(check_renderer) -> str:
    """The OpenGL renderer string the gl rows ran on, and whether that is a CPU (Mesa's llvmpipe) or a GPU."""
    from dataforge.errors import InputError

    try:
        device = check_renderer("gl")
    except InputError as err:
        return f"none ({err})"
    kind = "CPU, Mesa's software rasteriser: no GPU here" if device.startswith(("llvmpipe", "softpipe")) else "GPU"
    return f"{device} ({kind})"


def run_all(table: Table, sizes: Sizes, root) -> None:
    machine = parallel_speedups(sizes.machine_pairs)
    local = local_builds(table, FULL_FACE, sizes.limit_224, (1, 2), root, sizes.local_repeats)
    speedup(table, f"local, {FULL_FACE} px, {sizes.limit_224} episodes", local, machine)
    gl_build_rows(table, sizes, root, local)
    shipped_demo_balance(table)
    memory_build(table, sizes, root / "memory-224")
    large = local_builds(table, 448, sizes.limit_448, (1,), root)
    peak(table, "448 px, 1 worker, one-episode shards", large[1][1], target=False)
    ray_rows(table, sizes, root)
    memory_growth_rows(table, sizes, root / "memory", steps_bytes_per_row(root / f"local-{FULL_FACE}-1"))
    renderer_rows(table, sizes.render_repeat)
    scale_rows(table)
    panorama_rows(table, sizes.panorama_repeat)

if __name__ == "__main__":
    main()
