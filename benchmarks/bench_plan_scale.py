"""A build of R2R-CE train size, simulated: planning, shards, manifest, resume, and a projection of the wall time.

    python benchmarks/bench_plan_scale.py [--episodes 10819] [--scenes 61] [--cost-episodes 2]
    python benchmarks/bench_plan_scale.py --quick      # 400 episodes, one for the cost: 3 min on a loaded 2-core machine

R2R-CE train has 10,819 episodes over 61 MP3D scenes (about 320K step samples). This writes R2R-CE files of as
many synthetic episodes (the demo house's routes, each scene id a link to the demo house), then measures, with
the r2r_ce recipe (224 px, 256 MB shards):

- planning: ``plan_build`` (reads and replays every episode), its seconds and the driver's peak RSS growth;
- the shards: how many, and their estimated sizes;
- a finished build's folder, made without rendering: every shard's record with its real episodes and each
  file as a sparse placeholder (zeros) of the shard's estimated size with its real sha256, then the manifest
  that finishing writes: its bytes and seconds;
- resume with every shard done: ``build`` on that folder (planning included, and the sha256 of every kept
  file, as resume verifies them), which renders nothing;
- the cost of a sample at 224 px: a real build of ``cost-episodes`` episodes on one worker, and from it the
  projected wall time of the whole build on one core. No projection to more cores is made: it would need a
  speed-up measured on that many cores, and this script measures none (``benchmarks/run.py`` measures the
  2 vs 1 workers speed-up, local and on Ray, next to the machine's own).
"""
from __future__ import annotations

import argparse
import gzip
import hashlib
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

from memory_sampler import TreeSampler, resident_bytes

from dataforge.builder import build
from dataforge.inputs import input_fingerprint
from dataforge.metadata import finish_dataset
from dataforge.description import REASONING_DIR, STEPS_DIR
from dataforge.output_folder import scene_fingerprints, shard_record_name, write_build_file
from dataforge.planning import estimated_step_bytes, plan_build
from dataforge.recipe import load_recipe, recipe_hash
from dataforge.storage import open_storage
from dataforge.synthetic import write_demo

RECIPE = Path(__file__).resolve().parents[1] / "recipes" / "r2r_ce.yaml"
SPLIT = "train"
R2R_CE_TRAIN_SAMPLES = 320_000  # about 30 merged steps an episode; the demo house's routes are longer


def write_split(root: Path, episodes: int, scenes: int) -> tuple[Path, Path]:
    """R2R-CE files of ``episodes`` episodes (the demo house's routes, cycled) over ``scenes`` scene ids, each
    a link to the demo house: (episodes folder, scenes root)."""
    demo_scenes, demo_episodes = write_demo(root / "demo", seed=0, num_episodes=48, up_axis="y")
    base = json.loads(gzip.decompress((demo_episodes / "demo" / "demo.json.gz").read_bytes()))["episodes"]
    base_gt = json.loads(gzip.decompress((demo_episodes / "demo" / "demo_gt.json.gz").read_bytes()))
    house = next(demo_scenes.rglob("*.glb"))
    scenes_root = root / "scene_datasets"
    records, gt = [], {}
    for i in range(episodes):
        scan = f"scan{i % scenes:02d}"
        mesh = scenes_root / "mp3d" / scan / f"{scan}.glb"
        if not mesh.exists():
            mesh.parent.mkdir(parents=True)
            mesh.symlink_to(house)
        source = base[i % len(base)]
        records.append({**source, "episode_id": i + 1, "trajectory_id": i + 1, "scene_id": f"mp3d/{scan}/{scan}.glb"})
        gt[str(i + 1)] = base_gt[str(source["episode_id"])]
    split_dir = root / "episodes" / SPLIT
    split_dir.mkdir(parents=True)
    (split_dir / f"{SPLIT}.json.gz").write_bytes(gzip.compress(json.dumps({"episodes": records}).encode()))
    (split_dir / f"{SPLIT}_gt.json.gz").write_bytes(gzip.compress(json.dumps(gt).encode()))
    return root / "episodes", scenes_root


def zeros_sha256(sizes: set[int]) -> dict[int, str]:
    """{n: sha256 of n zero bytes} for each size, in one pass over the largest."""
    digests, h, done = {}, hashlib.sha256(), 0
    block = bytes(1 << 20)
    for n in sorted(sizes):
        while done < n:
            step = min(len(block), n - done)
            h.update(block[:step])
            done += step
        digests[n] = h.copy().hexdigest()
    return digests


def placeholder_folder(recipe, plan, out_dir: Path) -> int:
    """A finished build's folder without rendering: meta/build.json, each shard's record (its real episodes)
    and sparse files (zeros) of the estimated sizes, with their sha256. Returns the bytes the files stand for."""
    storage = open_storage(out_dir)
    scenes = scene_fingerprints({shard.scene_id: shard.scene_path for shard in plan.shards}, {})
    write_build_file(storage, recipe_hash(recipe), input_fingerprint(recipe, plan.inputs), scenes)
    step_bytes, total = estimated_step_bytes(recipe), 0
    sizes = {shard.name: {"steps": shard.num_steps * step_bytes, "reasoning": len(shard.episodes) * 9 * 15_000}
             for shard in plan.shards}
    digests = zeros_sha256({n for shard in sizes.values() for n in shard.values()})
    for shard in plan.shards:
        ids = [str(e.episode_id) for e in shard.episodes]
        files = {}
        for kind, folder, rows in (("steps", STEPS_DIR, shard.num_steps), ("reasoning", REASONING_DIR, len(ids))):
            nbytes = sizes[shard.name][kind]
            path = out_dir / folder / f"{shard.name}.parquet"
            path.parent.mkdir(parents=True, exist_ok=True)
            with open(path, "wb") as f:
                f.truncate(nbytes)
            files[kind] = {"path": f"{folder}/{shard.name}.parquet", "rows": rows, "bytes": nbytes,
                           "sha256": digests[nbytes]}
            total += nbytes
        storage.write_json_atomic(shard_record_name(shard.name), {
            "name": shard.name, "index": shard.index, "split": shard.split, "scene_id": shard.scene_id,
            "device": "", "sources": ids, "episodes": ids, "skipped": [], "files": files})
    return total


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=10_819)
    parser.add_argument("--scenes", type=int, default=61)
    parser.add_argument("--cost-episodes", type=int, default=2, help="episodes built at 224 px for the cost")
    parser.add_argument("--quick", action="store_true", help="400 episodes and one cost episode (the other "
                                                             "figures scale with the episodes)")
    args = parser.parse_args()
    if args.quick:
        args.episodes, args.cost_episodes = 400, 1
    root = Path(tempfile.mkdtemp(prefix="bench_plan_scale-"))
    try:
        run(root, args)
    finally:
        shutil.rmtree(root, ignore_errors=True)


def run(root: Path, args) -> None:
    started = time.perf_counter()
    episodes_dir, scenes_root = write_split(root, args.episodes, args.scenes)
    print(f"wrote {args.episodes} episodes over {args.scenes} scenes in {time.perf_counter() - started:.1f} s")
    recipe = load_recipe(RECIPE, overrides={"inputs.path": str(episodes_dir), "inputs.split": SPLIT,
                                            "inputs.scenes_root": str(scenes_root), "inputs.up_axis": "y",
                                            "output.dir": str(root / "out"), "progress": False})
    before = resident_bytes(os.getpid())
    with TreeSampler(os.getpid()) as sampler:
        started = time.perf_counter()
        plan = plan_build(recipe)
        planning_s = time.perf_counter() - started
    samples = sum(shard.num_steps for shard in plan.shards)
    sizes = sorted(shard.num_steps * estimated_step_bytes(recipe) for shard in plan.shards)
    print(f"planning: {planning_s:.1f} s for {args.episodes} episodes ({1e3 * planning_s / args.episodes:.2f} ms "
          f"each), {samples} samples; driver RSS {before / 2**20:.0f} MiB before, peak "
          f"{sampler.peak.process_rss / 2**20:.0f} MiB (+{(sampler.peak.process_rss - before) / 2**20:.0f} MiB)")
    print(f"shards: {len(plan.shards)} (estimated {sizes[0] / 1e6:.0f} to {sizes[-1] / 1e6:.0f} MB, median "
          f"{sizes[len(sizes) // 2] / 1e6:.0f} MB; {estimated_step_bytes(recipe) / 1e3:.0f} kB a sample)")

    out = root / "out"
    total_bytes = placeholder_folder(recipe, plan, out)
    records = [json.loads((out / shard_record_name(s.name)).read_text()) for s in plan.shards]
    started = time.perf_counter()
    finish_dataset(recipe, open_storage(out), records, plan.skipped, recipe_hash(recipe))
    finish_s = time.perf_counter() - started
    print(f"manifest: {(out / 'meta' / 'manifest.json').stat().st_size / 1e3:.0f} kB for {len(records)} shards "
          f"({total_bytes / 1e9:.0f} GB of shard files), written with info and card in {finish_s:.2f} s")

    started = time.perf_counter()
    resumed = build(recipe)
    resume_s = time.perf_counter() - started
    assert resumed.shards_skipped_done == len(plan.shards) and resumed.samples == samples
    print(f"resume with every shard done: {resume_s:.1f} s, planning again and the sha256 of "
          f"{total_bytes / 1e9:.0f} GB of kept files included (nothing rendered)")

    cost_dir = root / "cost"
    cost = build(recipe.with_overrides(out=cost_dir, limit=args.cost_episodes, workers=1))
    per_sample_s = cost.seconds / cost.samples
    print(f"cost at 224 px: {cost.samples} samples in {cost.seconds:.1f} s on one worker "
          f"({per_sample_s * 1e3:.0f} ms a sample, scene load included)")
    for what, count in ((f"these {samples} samples", samples), (f"R2R-CE train's ~{R2R_CE_TRAIN_SAMPLES} samples",
                                                                  R2R_CE_TRAIN_SAMPLES)):
        print(f"projected wall time of {what} on one core: {_duration(count * per_sample_s)}")


def _duration(seconds: float) -> str:
    return f"{seconds / 3600:.1f} h" if seconds >= 3600 else f"{seconds / 60:.0f} min"


if __name__ == "__main__":
    sys.exit(main())
