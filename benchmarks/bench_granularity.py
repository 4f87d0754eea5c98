"""What primitive granularity costs: the demo house built at 224 px with merged steps (today's default) and
with the frame after every primitive action as history, as rows, or as table frames alone.

    python benchmarks/bench_granularity.py [--limit 2] [--way merged history rows table]

Each way is one build (``dataforge.builder.build``, no progress bar, one worker) of recipes/demo.yaml; it prints
per way: step rows, ms per step row (the build's wall time, planning included, over its rows), the render
stage's seconds, seconds per episode, and per episode the poses rendered with their panorama and the poses rendered as the
monocular frame alone (what ``worker.Trajectory.poses_to_render`` asks for, counted from the plan). The
machine may be shared: compare ways run one after another in one call, and repeat when they drift.
"""
from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from dataforge.builder import build
from dataforge.planning import plan_build
from dataforge.recipe import load_recipe
from dataforge.worker import Trajectory

DEMO_RECIPE = Path(__file__).resolve().parents[1] / "recipes" / "demo.yaml"
WAYS = {"merged": {}, "history": {"history.source": "primitive"}, "rows": {"step_rows": "primitive"},
        "table": {"output.frames_table": True}}


def poses_per_episode(recipe) -> tuple[float, float]:
    """Mean poses rendered per episode with a panorama, and as the monocular frame alone."""
    episodes = [episode for shard in plan_build(recipe).shards for episode in shard.episodes]
    panorama = mono = 0
    for episode in episodes:
        poses, with_panorama = Trajectory(episode).poses_to_render(recipe)
        panorama += len(with_panorama)
        mono += len(poses) - len(with_panorama)
    return panorama / len(episodes), mono / len(episodes)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--limit", type=int, default=2)
    parser.add_argument("--way", nargs="+", choices=list(WAYS), default=list(WAYS))
    args = parser.parse_args()
    print(f"{'way':8} {'rows':>5} {'ms/row':>7} {'s/episode':>9} {'render s':>8} {'pano poses/ep':>13} "
          f"{'mono poses/ep':>13}")
    with tempfile.TemporaryDirectory() as tmp:
        for way in args.way:
            recipe = load_recipe(DEMO_RECIPE).with_overrides(out=Path(tmp) / way, limit=args.limit,
                                                             overrides=WAYS[way])
            panorama, mono = poses_per_episode(recipe)
            summary = build(recipe, overwrite=True, progress=False)
            print(f"{way:8} {summary.samples:5d} {1000 * summary.seconds / summary.samples:7.1f} "
                  f"{summary.seconds / summary.episodes:9.2f} {summary.timings['render']:8.1f} {panorama:13.1f} "
                  f"{mono:13.1f}", flush=True)


if __name__ == "__main__":
    main()
