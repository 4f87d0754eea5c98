"""Cost of an ablation study: the shipped method spec built in one run vs its variants built one by one.

    python benchmarks/bench_ablate.py [--limit 4] [--spec recipes/ablations/method.yaml]

Prints each variant's separate build time, the one-run ablation time, and the ratio of the ablation to one
variant's build (the target is <= 2.5x for the method's five variants).
"""
from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from dataforge.ablate import ablate, load_ablation
from dataforge.builder import build

REPO = Path(__file__).resolve().parents[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--spec", default=str(REPO / "recipes" / "ablations" / "method.yaml"))
    parser.add_argument("--limit", type=int, default=4, help="episodes per build")
    args = parser.parse_args()

    spec = load_ablation(args.spec)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        build(spec.base, out=tmp / "warm-up", limit=1, progress=False)  # generate the demo house, load caches
        separate = {}
        for variant in spec.variants:
            started = time.perf_counter()
            summary = build(variant.recipe, out=tmp / "one-by-one" / variant.name, limit=args.limit,
                            progress=False)
            separate[variant.name] = (time.perf_counter() - started, summary.samples)
        started = time.perf_counter()
        report = ablate(args.spec, out=tmp / "together", limit=args.limit, progress=False, previews=False)
        together = time.perf_counter() - started

    print(f"{'variant':<20} {'samples':>8} {'own build (s)':>14}")
    for name, (seconds, samples) in separate.items():
        print(f"{name:<20} {samples:>8} {seconds:>14.2f}")
    one = min(seconds for seconds, _ in separate.values())
    total = sum(seconds for seconds, _ in separate.values())
    print(f"one by one: {total:.2f} s for {len(separate)} variants; cheapest single variant {one:.2f} s")
    print(f"in one run: {together:.2f} s ({report.render_groups} distinct renders)")
    print(f"ratio one-run / one variant: {together / one:.2f}x (target <= 2.5x); "
          f"one-run / one-by-one: {together / total:.2f}x")


if __name__ == "__main__":
    main()
