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
    times = [seconds for seconds, _ in separate.values()]
    total, cheapest, mean = sum(times), min(times), sum(times) / len(times)
    base = build_seconds_of_base(spec, separate)
    print(f"one by one: {total:.2f} s for {len(separate)} variants (mean {mean:.2f} s, cheapest {cheapest:.2f} s)")
    print(f"in one run: {together:.2f} s ({report.render_groups} distinct renders); "
          f"{together / total:.2f}x the one-by-one total")
    print(f"one run / one variant's build (target <= 2.5x): {together / base:.2f}x the base recipe's variant, "
          f"{together / mean:.2f}x the mean variant, {together / cheapest:.2f}x the cheapest")


def build_seconds_of_base(spec, separate) -> float:
    """Build time of the variant whose recipe is the base recipe's (no effective override), else the mean."""
    base = spec.base.to_dict()
    for variant in spec.variants:
        if {k: v for k, v in variant.recipe.to_dict().items() if k != "output"} == \
                {k: v for k, v in base.items() if k != "output"}:
            return separate[variant.name][0]
    return sum(seconds for seconds, _ in separate.values()) / len(separate)


if __name__ == "__main__":
    main()
