"""Peak memory of a build against the number of episodes, over its whole process tree.

    python benchmarks/bench_memory.py [--episodes 100 1000] [--face 16] [--workers 2]

Builds ``inputs.synthetic.episodes`` demo episodes (all of them) in a child process while /proc is sampled
every 100 ms (Linux only; see memory_sampler.py). At a low resolution the shard and row-group sizes are
scaled so that a shard and a row group hold as many rows as the defaults do at 224 px: each row is smaller,
but what grows with the number of episodes, shards or rows shows up just the same.
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

from bench_build import DEFAULT_ROW_GROUP_BYTES, DEFAULT_SHARD_BYTES, FULL_FACE, bench_dir, build_in_child, \
    prepare_inputs, steps_bytes_per_row, write_recipe


def bytes_per_row(face: int, root: Path) -> float:
    """Encoded bytes per steps row at ``face`` px, measured on a one-episode build."""
    out = root / f"probe-{face}"
    recipe = write_recipe(root / f"probe-{face}.yaml", face=face, episodes=1, out=out)
    prepare_inputs(recipe)
    build_in_child(recipe, out)
    return steps_bytes_per_row(out)


def scaled_sizes(face: int, root: Path, full_bytes_per_row: float | None = None) -> tuple[int, int]:
    """(shard_bytes, row_group_bytes) that hold as many rows at ``face`` px as the defaults at 224 px.

    Shards are cut by estimated bytes, which scale with the pixel count; row groups by the actual encoded
    bytes, whose ratio (headers weigh more in small images) is measured.
    """
    full = full_bytes_per_row or bytes_per_row(FULL_FACE, root)
    shard_bytes = round(DEFAULT_SHARD_BYTES * (face / FULL_FACE) ** 2)
    return shard_bytes, round(DEFAULT_ROW_GROUP_BYTES * bytes_per_row(face, root) / full)


def memory_growth(episode_counts, face: int, workers: int, root: Path, full_bytes_per_row: float | None = None):
    """({episodes: (summary, PeakMemory)}, (shard_bytes, row_group_bytes)) of ``workers``-worker builds of
    each number of demo episodes at ``face`` px, with sizes from ``scaled_sizes``."""
    root.mkdir(parents=True, exist_ok=True)
    shard_bytes, row_group_bytes = scaled_sizes(face, root, full_bytes_per_row)
    results = {}
    for count in episode_counts:
        out = root / f"memory-{count}"
        recipe = write_recipe(root / f"memory-{count}.yaml", face=face, episodes=count, out=out,
                              shard_bytes=shard_bytes, row_group_bytes=row_group_bytes, workers=workers)
        prepare_inputs(recipe)  # episodes generated before measuring, as any later build finds them
        results[count] = build_in_child(recipe, out)
    return results, (shard_bytes, row_group_bytes)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, nargs="+", default=[100, 1000])
    parser.add_argument("--face", type=int, default=16, help="panorama face and camera size, pixels")
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    started = time.perf_counter()
    with bench_dir("memory") as root:
        results, (shard_bytes, row_group_bytes) = memory_growth(args.episodes, args.face, args.workers, root)
    print(f"{args.face} px, {args.workers} workers, shard_bytes {shard_bytes}, row_group_bytes {row_group_bytes}")
    for count, (summary, peak) in results.items():
        print(f"  {count:5d} episodes, {summary['samples']:6d} samples, {summary['shards']:3d} shards, "
              f"{summary['seconds']:5.1f} s: peak PSS {peak.tree_pss / 2**20:6.1f} MiB, RSS "
              f"{peak.tree_rss / 2**20:6.1f} MiB (sums over {peak.processes} processes), largest process "
              f"{peak.process_rss / 2**20:6.1f} MiB")
    print(f"({time.perf_counter() - started:.0f} s)")


if __name__ == "__main__":
    main()
