"""How well this machine itself runs two processes at once: the ceiling of any 2-worker speed-up.

    python benchmarks/bench_machine.py [--pairs 5]

A fixed numpy load (sorting a 2.4 MB array, about a second) runs in one process, then in two processes at once;
the speed-up is twice the one-process wall time over the wall time of the pair (both loads handed out to both
results back). Perfectly parallel work with nothing
shared gives 2.0 on two idle cores. On a virtual machine whose cores the host also gives to others, the
figure drifts from one pair to the next, and a build's 2 vs 1 workers speed-up cannot be better than it.
"""
from __future__ import annotations

import argparse
import multiprocessing
import statistics
import time

import numpy as np

SORTS = 400


def fixed_load(_=None) -> float:
    """Seconds to sort the same 300,000 floats ``SORTS`` times."""
    values = np.random.default_rng(0).random(300_000)
    started = time.perf_counter()
    for _ in range(SORTS):
        np.sort(values)
    return time.perf_counter() - started


def parallel_speedups(pairs: int = 5) -> list[float]:
    """Speed-up of the fixed load in two processes at once over one process, for ``pairs`` back-to-back
    measurements (one warm-up first). Both times are wall times taken here, around the whole call: the pair's
    is from handing out both loads to having both results, so two loads that ran one after the other give
    1.0, whatever each one's own timing says."""
    with multiprocessing.get_context("spawn").Pool(2) as pool:
        pool.map(fixed_load, [0, 0])
        speedups = []
        for _ in range(pairs):
            one = wall_seconds(pool.apply, fixed_load)
            two = wall_seconds(pool.map, fixed_load, [0, 0], chunksize=1)
            speedups.append(2 * one / two)
    return speedups


def wall_seconds(call, *args, **kwargs) -> float:
    """Wall seconds of ``call(*args, **kwargs)``."""
    started = time.perf_counter()
    call(*args, **kwargs)
    return time.perf_counter() - started


def summary_text(speedups: list[float]) -> str:
    return (f"median {statistics.median(speedups):.2f}x, range {min(speedups):.2f}-{max(speedups):.2f}x "
            f"over {len(speedups)} pairs")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, default=5, help="1-process / 2-process measurements")
    args = parser.parse_args()
    speedups = parallel_speedups(args.pairs)
    print("this machine, 2 vs 1 processes of a fixed numpy load: " + summary_text(speedups) +
          " (" + ", ".join(f"{s:.2f}" for s in speedups) + ")")


if __name__ == "__main__":
    main()
