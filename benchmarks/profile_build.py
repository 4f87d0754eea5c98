"""Where a demo build's CPU time goes: cProfile of a one-worker build, grouped into the stages of the hot path.

    python benchmarks/profile_build.py [--face 224] [--limit 3] [--top 25]

The build runs in this process (inline executor) under cProfile with a CPU-time clock, so other processes on
the machine do not inflate the figures. A one-episode build runs first, so that one-time costs (importing
open3d, about 1 s per process; loading the scene) stay out. Prints CPU seconds and ms per sample for each
part of the hot path, then the functions with the most own time.
"""
from __future__ import annotations

import argparse
import cProfile
import pstats
import time

from bench_build import FULL_FACE, bench_dir, prepare_inputs, write_recipe

from dataforge.builder import build

# (label, file suffix, function name, "cum" or "own" time); indented labels are parts of the one above.
# cProfile sees C functions of extension modules (cv2, open3d) but not Cython ones (pyarrow's from_pylist),
# whose time goes to their caller.
PARTS = [
    ("render: total", "render/raycast.py", "render", "cum"),
    ("  Embree ray casting (open3d cast_rays)", "~", "<built-in method open3d.pybind.t.geometry.cast_rays>", "own"),
    ("  shading (SceneColors.shade)", "render/shading.py", "shade", "cum"),
    ("encode: total", "dataforge/samples.py", "encode", "cum"),
    ("  cv2.imencode (JPEG + PNG)", "~", "<imencode>", "own"),
    ("  depth colour mapping (depth.encode_rgb)", "dataforge/depth.py", "encode_rgb", "cum"),
    ("  RGB -> BGR (cv2.cvtColor)", "~", "<cvtColor>", "own"),
    ("rows: episode_rows (dicts, prompts)", "dataforge/samples.py", "episode_rows", "cum"),
    ("steps: episode_steps (replay + merge)", "dataforge/samples.py", "episode_steps", "cum"),
    ("write: ShardWriter.flush (rows -> Arrow -> Parquet)", "dataforge/shards.py", "flush", "cum"),
    ("  ParquetWriter.write_table", "pyarrow/parquet/core.py", "write_table", "cum"),
    ("write: file sha256", "dataforge/shards.py", "file_sha256", "cum"),
    ("write: fsync + rename", "dataforge/shards.py", "fsync_rename", "cum"),
    ("plan: plan_build (read + replay all)", "dataforge/planning.py", "plan_build", "cum"),
]


def part_seconds(stats: pstats.Stats) -> dict[str, float]:
    """CPU seconds of each entry of PARTS (0 when the function was not called)."""
    found = {label: 0.0 for label, *_ in PARTS}
    for (filename, _, name), (_, _, own, cum, _) in stats.stats.items():
        for label, suffix, function, kind in PARTS:
            if name == function and (filename == suffix or filename.endswith(suffix)):
                found[label] += cum if kind == "cum" else own
    return found


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--face", type=int, default=FULL_FACE)
    parser.add_argument("--limit", type=int, default=3)
    parser.add_argument("--top", type=int, default=25, help="functions listed by own time")
    args = parser.parse_args()
    with bench_dir("profile") as root:
        recipe = write_recipe(root / "profile.yaml", face=args.face, out=root / "out", shard_bytes="16MB")
        prepare_inputs(recipe)
        build(recipe, limit=1, progress=False)  # imports, caches and the scene load, outside the profile
        profiler = cProfile.Profile(time.process_time)
        profiler.enable()
        summary = build(recipe, limit=args.limit, overwrite=True, progress=False)
        profiler.disable()
    stats = pstats.Stats(profiler)
    total = stats.total_tt
    print(f"{args.face} px, {summary.samples} samples, {summary.shards} shards: {total:.2f} CPU s "
          f"({1e3 * total / summary.samples:.1f} ms/sample); stage timers: "
          + ", ".join(f"{k} {v:.2f} s" for k, v in summary.timings.items()))
    for label, seconds in part_seconds(stats).items():
        print(f"  {label:52s} {seconds:7.2f} s {1e3 * seconds / summary.samples:7.2f} ms/sample "
              f"{100 * seconds / total:5.1f} %")
    stats.sort_stats("tottime").print_stats(args.top)


if __name__ == "__main__":
    main()
