"""Speed of recovery rollouts on the demo house, against the oracle walking alone.

    python benchmarks/bench_recovery.py [--episodes 12] [--rollouts 2] [--beta 0.2] [--threads 1]

Prints primitive steps per second of the oracle alone (beta 0: one decision and one move per step), of
perturbed rollouts (the same per step, plus the deviations' moves), and merged step samples per second of
recovery_step_samples (the oracle's plans from every merged step's pose), all on one ray-casting thread by
default, as a build worker runs them.
"""
from __future__ import annotations

import argparse
import tempfile
import time

from dataforge.recipe import ActionsConfig, RecoveryConfig
from dataforge.recovery import Collider, Oracle, RecoveryStats, recovery_rollouts, recovery_step_samples
from dataforge.scenes import load_scene, resolve_scene_path
from dataforge.synthetic import write_demo
from dataforge.trajectories import read_episodes


def timed(fn):
    start = time.perf_counter()
    result = fn()
    return result, time.perf_counter() - start


def oracle_walks(scene, episodes, threads):
    """Primitive steps of the oracle walking every episode alone."""
    steps = 0
    for episode in episodes:
        config = RecoveryConfig()
        oracle = Oracle(episode, Collider(scene, config.agent, threads=threads), config.stop_radius_m)
        pose, progress = episode.start, 0
        while steps < 10 ** 6:
            action, progress = oracle.act(pose, progress)
            steps += 1
            if action == 0:
                break
            pose = oracle.step(pose, action)
    return steps


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=12)
    parser.add_argument("--rollouts", type=int, default=2)
    parser.add_argument("--beta", type=float, default=0.2)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        scenes_root, episodes_dir = write_demo(tmp, seed=0, num_episodes=args.episodes)
        episodes = list(read_episodes("r2r_ce", episodes_dir, split="demo"))
        scene = load_scene(resolve_scene_path(scenes_root, episodes[0].scene_id))
    _, build_seconds = timed(lambda: Collider(scene).clearance([episodes[0].start.position]))
    print(f"demo house: {scene.triangle_count} triangles, ray-casting structure built and first query in "
          f"{1e3 * build_seconds:.0f} ms; {len(episodes)} episodes, {args.threads} thread(s)")

    steps, seconds = timed(lambda: oracle_walks(scene, episodes, args.threads))
    print(f"  oracle alone        {steps / seconds:8.0f} steps/s   ({steps} steps in {seconds:.2f} s)")

    config = RecoveryConfig(beta=args.beta, rollouts=args.rollouts, seed=0)
    results, seconds = timed(lambda: [recovery_rollouts(e, scene, config) for e in episodes])
    stats = sum((s for _, s in results), RecoveryStats())
    print(f"  recovery rollouts   {stats.steps / seconds:8.0f} steps/s   ({stats.steps} steps of {stats.kept} kept "
          f"rollouts in {seconds:.2f} s; beta {args.beta}, {stats.deviation_steps} deviating steps, dropped "
          f"{dict(stats.dropped) or 0})")

    rollouts = [r for rs, _ in results for r in rs]
    samples, seconds = timed(lambda: sum(len(recovery_step_samples(r, ActionsConfig(), 3)) for r in rollouts))
    print(f"  step samples        {samples / seconds:8.0f} samples/s ({samples} merged steps labelled with 3 "
          f"oracle actions in {seconds:.2f} s)")


if __name__ == "__main__":
    main()
