"""Speed of closed-loop rollout collection against a build from ground truth, and the policy's batching.

    python benchmarks/bench_dagger.py [--episodes 8] [--size 128] [--batch 8] [--repeats 2]

Builds the demo house's episodes twice in this process, one worker, each build into a fresh folder: from the
ground truth (the episodes' own actions) and as rollouts of the ``expert`` policy (``dagger.p: 0``: the
policy drives every step; it observes no image, so what is measured is the loop itself: the expert's decision
at every pose, the collision-aware motion, the geodesic metrics, then the rows as any build makes them). The
expert walks about the reference's length, so both builds make about the same number of samples; the figure
judged is seconds per sample, rollouts over ground truth (target: within 1.3x). The fastest of ``--repeats``
runs of each counts (the machine's speed drifts). Then a policy that observes RGB (it goes forward, asked once
per step for every waiting episode of the batch) reports observations per policy call.
"""
from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from dataforge.builder import build
from dataforge.policies import register_policy
from dataforge.recipe import load_recipe

DEMO_RECIPE = Path(__file__).resolve().parents[1] / "recipes" / "demo.yaml"
TARGET = 1.3


class LookingForward:
    """Observes the RGB frame and goes forward: the loop renders every observation, the policy is trivial."""

    observes = {"rgb"}

    def reset(self, episode) -> None:
        pass

    def act(self, observations) -> list[int]:
        return [1 for _ in observations]


def timed_build(recipe, out: Path):
    started = time.perf_counter()
    summary = build(recipe, out=out, overwrite=True, progress=False)
    return summary, time.perf_counter() - started


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=8)
    parser.add_argument("--size", type=int, default=128, help="camera and cube face pixels")
    parser.add_argument("--batch", type=int, default=8, help="dagger.batch_size")
    parser.add_argument("--repeats", type=int, default=2)
    args = parser.parse_args()
    base = {"inputs.synthetic.episodes": args.episodes, "camera.width": args.size, "camera.height": args.size,
            "panorama.face_size": args.size, "output.shard_bytes": "10GB", "progress": False, "workers": 1}
    ground_truth = load_recipe(DEMO_RECIPE, base)
    rollouts = load_recipe(DEMO_RECIPE, {**base, "dagger.policy": "expert", "dagger.p": 0.0,
                                         "dagger.batch_size": args.batch})
    register_policy("looking_forward", lambda worker_index, device: LookingForward())
    looking = load_recipe(DEMO_RECIPE, {**base, "dagger.policy": "looking_forward", "dagger.p": 0.0,
                                        "dagger.max_steps": 40, "dagger.intervene_after": None,
                                        "dagger.batch_size": args.batch})
    with tempfile.TemporaryDirectory() as tmp:
        best = {}
        for repeat in range(args.repeats):
            for name, recipe in (("ground truth", ground_truth), ("expert rollouts", rollouts)):
                summary, seconds = timed_build(recipe, Path(tmp) / name.replace(" ", "_"))
                if name not in best or seconds / summary.samples < best[name][1] / best[name][0].samples:
                    best[name] = (summary, seconds)
        print(f"demo house, {args.episodes} episodes, {args.size} px camera and faces, 1 worker, fastest of "
              f"{args.repeats}:")
        for name, (summary, seconds) in best.items():
            stages = ", ".join(f"{stage} {secs:.1f}s" for stage, secs in summary.timings.items())
            print(f"  {name:16} {summary.samples:5d} samples in {seconds:6.1f} s = "
                  f"{1e3 * seconds / summary.samples:6.1f} ms a sample ({stages})")
        (gt, gt_s), (ro, ro_s) = best["ground truth"], best["expert rollouts"]
        ratio = (ro_s / ro.samples) / (gt_s / gt.samples)
        print(f"  rollouts / ground truth: {ratio:.2f}x per sample (target <= {TARGET}x: "
              f"{'yes' if ratio <= TARGET else 'NO'}); expert metrics: success {ro.dagger['success']:.2f}, "
              f"spl {ro.dagger['spl']:.2f}")
        print(f"  expert policy: {ro.dagger['policy_observations']} observations in {ro.dagger['policy_calls']} "
              f"calls = {ro.dagger['policy_observations'] / max(ro.dagger['policy_calls'], 1):.2f} per call")
        summary, seconds = timed_build(looking, Path(tmp) / "looking")
        metrics = summary.dagger
        print(f"  an RGB-observing policy (batch {args.batch}): {metrics['policy_observations']} observations in "
              f"{metrics['policy_calls']} calls = {metrics['policy_observations'] / metrics['policy_calls']:.2f} "
              f"per call, {seconds:.1f} s for {summary.samples} samples")


if __name__ == "__main__":
    main()
