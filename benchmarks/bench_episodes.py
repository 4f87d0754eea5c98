"""Reading, replaying and planning augmented-size VLN-CE episode files: peak memory and episodes/s against
their size.

    python benchmarks/bench_episodes.py [--episodes 50000 500000] [--baseline 50000]
    python benchmarks/bench_episodes.py --episodes --full --baseline --plan 50000 200000 500000 \
        [--plan-before /path/to/an/older/checkout]
    python benchmarks/bench_episodes.py --episodes --full --baseline --build 500000 [--build-seconds 60]

Writes R2R-CE style splits of N episodes ({split}.json.gz and {split}_gt.json.gz, the ground truth in a
shuffled order as R2R-CE's own is; about 60 actions and 35 logged locations per episode, as R2R-CE's train
split averages) into ``bench_dir()``, once per N, then in a fresh child process per N reads every
record of the file with the streaming parser, looking its ground truth up in the on-disk index
(``--episodes``), and reads every episode with ``read_episodes("r2r_ce", ...)`` and replays it to poses
(``--full``: that path is bound by checking each field and making each Pose, about 1 ms per episode on an
idle core), printing the child's peak RSS and episodes per second. ``--baseline`` also times the old way,
``json.load`` of both files. ``--plan`` runs ``plan_build`` of an R2R-CE recipe on the split (its 800 scene
ids resolved to empty files: planning opens no mesh) with its progress bars on a pseudo-terminal, and prints
the planning time, the child's peak RSS, the shards and the seconds from the child's start to its first
progress output; ``--plan-before DIR`` does the same with the dataforge checkout in DIR (an older planning,
for comparison). ``--build`` runs ``dataforge build`` of the split (64 px, 2 workers; the scene ids linked to
the demo house) with its progress on a pseudo-terminal, until ``--build-seconds`` after the build bar first
counts samples, then interrupts it (as Ctrl-C): it prints when each phase first showed its progress and the
peak memory of the build's process tree. Memory flat in N is the target: the streaming read holds one chunk of the file and one
episode at a time, and planning one episode and the shard list.
"""
from __future__ import annotations

import argparse
import fcntl
import gzip
import json
import os
import pty
import re
import signal
import struct
import subprocess
import sys
import tempfile
import termios
import threading
import time
from contextlib import ExitStack
from pathlib import Path

import numpy as np
from memory_sampler import TreeSampler

from dataforge.synthetic import write_house

ROOT = Path(__file__).resolve().parents[1]
FORWARDS, TURNS = 35, 25  # per episode


def bench_dir() -> Path:
    """The splits' folder, kept between runs (they take minutes to write): under $DATAFORGE_BENCH_DIR (default:
    the system temp folder), never in the checkout, whose files a Ray build ships to its workers."""
    folder = Path(os.environ.get("DATAFORGE_BENCH_DIR") or tempfile.gettempdir()) / "dataforge-bench-episodes"
    folder.mkdir(parents=True, exist_ok=True)
    return folder


def episode_record(number: int, rng: np.random.Generator) -> dict:
    start = np.round(rng.uniform(-10, 10, 3), 4).tolist()
    return {"episode_id": number, "trajectory_id": number // 3, "scene_id": f"hm3d/train/{number % 800:05d}-"
            f"scene{number % 800:04d}/scene{number % 800:04d}.basis.glb", "start_position": start,
            "start_rotation": [0.0, 0.0, 0.0, 1.0], "info": {"geodesic_distance": 9.5},
            "goals": [{"position": start, "radius": 3.0}],
            "instruction": {"instruction_text": "Walk past the kitchen island, turn left at the hallway and stop "
                                                f"next to the second door on your right ({number})."},
            "reference_path": [start] * 5}


def gt_entry(record: dict, rng: np.random.Generator) -> dict:
    actions = [1] * FORWARDS + [2] * TURNS
    rng.shuffle(actions)
    start = np.asarray(record["start_position"])
    steps = np.cumsum(np.vstack([np.zeros(3), rng.normal(0, 0.02, (FORWARDS, 3))]), axis=0)
    return {"actions": actions + [0], "locations": np.round(start + steps, 5).tolist(), "forward_steps": FORWARDS}


TEMPLATES = 100  # distinct episodes, repeated under new ids: writing 500K episodes one by one takes minutes


def write_split(folder: Path, count: int) -> Path:
    """``folder/train/train.json.gz`` of ``count`` episodes and its gt, written once, entry by entry (episode
    k is template k % TEMPLATES under its own id)."""
    split = folder / "train"
    episodes_file, gt_file = split / "train.json.gz", split / "train_gt.json.gz"
    if gt_file.is_file():
        return split
    split.mkdir(parents=True, exist_ok=True)
    records = [episode_record(k, np.random.default_rng(k)) for k in range(TEMPLATES)]
    gt_texts = [json.dumps(gt_entry(r, np.random.default_rng(k))) for k, r in enumerate(records)]
    episode_texts = [json.dumps({**r, "episode_id": -1}).split("-1", 1) for r in records]
    with gzip.open(episodes_file.with_suffix(".tmp"), "wt", compresslevel=1) as out:
        out.write('{"episodes": [')
        for number in range(count):
            head, tail = episode_texts[number % TEMPLATES]
            out.write((", " if number else "") + head + str(number) + tail)
        out.write('], "instruction_vocab": {"word_list": ["walk", "stop"]}}')
    episodes_file.with_suffix(".tmp").rename(episodes_file)
    with gzip.open(gt_file.with_suffix(".tmp"), "wt", compresslevel=1) as out:
        out.write("{")
        for k, number in enumerate(np.random.default_rng(0).permutation(count).tolist()):
            out.write((", " if k else "") + f'"{number}": ' + gt_texts[number % TEMPLATES])
        out.write("}")
    gt_file.with_suffix(".tmp").rename(gt_file)
    return split


# A child's own peak RSS: its VmHWM. Not getrusage's ru_maxrss, which Linux carries over exec from the
# parent's memory at fork (this script's, over 100 MiB once it has imported dataforge.synthetic).
PEAK_RSS = """
def peak_rss():
    with open("/proc/self/status") as status:
        return int(status.read().split("VmHWM:")[1].split()[0]) * 1024
"""

STREAM = PEAK_RSS + """
import sys, time
from pathlib import Path
from dataforge.trajectories.jsonstream import array_items
from dataforge.trajectories.split_index import SplitIndex
started = time.perf_counter()
split = Path(sys.argv[1])
index = SplitIndex(split / "train_gt.json.gz")
indexed = time.perf_counter() - started
count = 0
for record in array_items(split / "train.json.gz", "episodes", "episodes"):
    episode_id = str(record["episode_id"])
    assert index.earlier_file(episode_id, split) is None and index.ground_truth(episode_id) is not None
    count += 1
index.close()
print(count, indexed, time.perf_counter() - started, peak_rss())
"""

CHILD = PEAK_RSS + """
import sys, time
from dataforge.trajectories import read_episodes, replay
started = time.perf_counter()
count = poses = 0
for episode in read_episodes("r2r_ce", sys.argv[1]):
    poses += len(replay(episode))
    count += 1
seconds = time.perf_counter() - started
print(count, poses, seconds, peak_rss())
"""

BASELINE = PEAK_RSS + """
import gzip, json, sys, time
started = time.perf_counter()
episodes = json.load(gzip.open(sys.argv[1] + "/train.json.gz"))["episodes"]
gt = json.load(gzip.open(sys.argv[1] + "/train_gt.json.gz"))
seconds = time.perf_counter() - started
print(len(episodes), len(gt), seconds, peak_rss())
"""


PLAN = PEAK_RSS + """
import sys, time
from dataforge.planning import plan_build
from dataforge.recipe import load_recipe
recipe = load_recipe(sys.argv[1])
started = time.perf_counter()
try:
    plan = plan_build(recipe, progress=True)
except TypeError:  # a planning from before its progress bars
    plan = plan_build(recipe)
seconds = time.perf_counter() - started
print(sum(len(s.episodes) for s in plan.shards), len(plan.shards), seconds,
      peak_rss())
"""


def run_child(code: str, split: Path, tree: Path = ROOT) -> list[str]:
    result = subprocess.run([sys.executable, "-c", code, str(split)], capture_output=True, text=True, check=True,
                            env={**os.environ, "PYTHONPATH": str(tree)})
    return result.stdout.split()


def plan_recipe(split: Path) -> Path:
    """An R2R-CE recipe of ``split`` beside it, its scene ids resolved to empty files under ``split/scenes``."""
    scenes = split / "scenes"
    for mesh in scene_files(scenes):
        mesh.parent.mkdir(parents=True, exist_ok=True)
        mesh.touch()
    recipe = split / "plan.yaml"
    recipe.write_text(json.dumps({"inputs": {"format": "r2r_ce", "path": str(split), "split": "train",
                                             "scenes_root": str(scenes), "up_axis": "y"},
                                  "output": {"dir": str(split / "out")}}))
    return recipe


def scene_files(scenes: Path) -> list[Path]:
    """The mesh paths under ``scenes`` of the 800 HM3D-style scene ids that ``episode_record`` gives."""
    return [scenes / "hm3d" / "train" / f"{number:05d}-scene{number:04d}" / f"scene{number:04d}.basis.glb"
            for number in range(800)]


BUILD_PX = 64  # camera and panorama faces: the rendering is not what is measured


def build_recipe(split: Path) -> Path:
    """An R2R-CE recipe of ``split`` beside it that renders, on 2 workers: its 800 scene ids are links to the
    demo house (the episodes' start positions are random, so many views look at its outside or at nothing)."""
    house = write_house(split / "house" / "house.glb")
    scenes = split / "linked-scenes"
    for mesh in scene_files(scenes):
        mesh.parent.mkdir(parents=True, exist_ok=True)
        if not mesh.is_symlink():
            mesh.symlink_to(house)
    recipe = split / "build.yaml"
    recipe.write_text(json.dumps({"inputs": {"format": "r2r_ce", "path": str(split), "split": "train",
                                             "scenes_root": str(scenes), "up_axis": "y"},
                                  "camera": {"width": BUILD_PX, "height": BUILD_PX},
                                  "panorama": {"face_size": BUILD_PX}, "workers": 2,
                                  "output": {"dir": str(split / "built")}}))
    return recipe


PLAN_BAR = b"plan: read"
BUILD_BAR = re.compile(rb"build: +\d+%\|[^|]*\| *[1-9]")  # the build bar once a sample is counted


def on_pty(argv: list[str], tree: Path, until: bytes | re.Pattern | None = None, linger_s: float = 0.0,
           markers: dict | None = None, sampler: bool = False) \
        -> tuple[str, dict[str, float], object]:
    """Run ``argv`` with the dataforge of ``tree``, its stderr a pseudo-terminal (so that tqdm draws): its
    stdout, the seconds from its start to the first output holding each of ``markers`` (bytes or a pattern;
    b"": any output), and with ``sampler``, the ``memory_sampler.PeakMemory`` of its process tree (else None).
    ``until``: interrupt it (SIGINT, as Ctrl-C) ``linger_s`` after it has written output holding these bytes
    (b"": any) or matching this pattern."""
    markers = markers or {"output": b"", "plan bar": PLAN_BAR}
    leader, follower = pty.openpty()
    fcntl.ioctl(follower, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 120, 0, 0))  # tqdm draws nothing 0 wide
    started = time.perf_counter()
    child = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=follower, text=True,
                             env={**os.environ, "PYTHONPATH": str(tree)})
    os.close(follower)
    seen: dict[str, float] = {}
    stop = threading.Event()

    def holds(data: bytes, marker) -> bool:
        return marker.search(data) is not None if isinstance(marker, re.Pattern) else marker in data

    def drain() -> None:  # a pty that nobody reads would block the child once its buffer is full
        while True:
            try:
                data = os.read(leader, 65536)
            except OSError:  # the child closed its end
                return
            if not data:
                return
            for name, marker in markers.items():
                if holds(data, marker):
                    seen.setdefault(name, time.perf_counter() - started)
            if until is not None and holds(data, until):
                stop.set()

    reader = threading.Thread(target=drain, daemon=True)
    reader.start()
    with ExitStack() as stack:
        peak = stack.enter_context(TreeSampler(child.pid)) if sampler else None
        if until is not None:
            stop.wait(timeout=3600)
            time.sleep(linger_s)
            child.send_signal(signal.SIGINT)
        out, _ = child.communicate()
    reader.join(timeout=5)
    os.close(leader)
    if child.returncode and until is None:
        raise RuntimeError(f"{argv[:3]} failed with exit {child.returncode}")
    return out, seen, peak.peak if peak else None


def shown(seconds: float | None) -> str:
    return f"{seconds:.1f} s" if seconds is not None else "none"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--episodes", type=int, nargs="*", default=[50_000, 500_000],
                        help="sizes whose files are streamed (records and ground-truth look-ups)")
    parser.add_argument("--full", type=int, nargs="*", default=[5_000, 50_000],
                        help="sizes read into Episodes and replayed to poses")
    parser.add_argument("--baseline", type=int, nargs="*", default=[50_000],
                        help="sizes at which json.load of both files is timed too")
    parser.add_argument("--plan", type=int, nargs="*", default=[],
                        help="sizes planned by plan_build (progress on a pseudo-terminal)")
    parser.add_argument("--build", type=int, nargs="*", default=[],
                        help="sizes built by `dataforge build` (scenes linked to the demo house), interrupted "
                             "--build-seconds after the first samples are counted")
    parser.add_argument("--build-seconds", type=float, default=60.0)
    parser.add_argument("--plan-before", type=Path, default=None,
                        help="a dataforge checkout whose plan_build is measured too, for comparison")
    args = parser.parse_args()
    for count in sorted(set(args.episodes) | set(args.full) | set(args.baseline) | set(args.plan)
                        | set(args.build)):
        started = time.perf_counter()
        split = write_split(bench_dir() / f"n{count}", count)
        sizes = [(split / name).stat().st_size / 1e6 for name in ("train.json.gz", "train_gt.json.gz")]
        print(f"{count} episodes: {sizes[0]:.1f} + {sizes[1]:.1f} MB gzipped (written in "
              f"{time.perf_counter() - started:.0f} s)")
        if count in args.episodes:
            read, indexed, seconds, rss = run_child(STREAM, split)
            assert int(read) == count, (read, count)
            print(f"  stream records + gt look-ups: {float(seconds):6.1f} s ({float(indexed):.1f} s indexing the "
                  f"gt), {count / float(seconds):7.0f} episodes/s, peak RSS {int(rss) / 2 ** 20:5.0f} MiB")
        if count in args.full:
            read, poses, seconds, rss = run_child(CHILD, split)
            assert int(read) == count, (read, count)
            print(f"  read_episodes + replay:       {float(seconds):6.1f} s, {count / float(seconds):7.0f} "
                  f"episodes/s, peak RSS {int(rss) / 2 ** 20:5.0f} MiB")
        if count in args.baseline:
            _, _, seconds, rss = run_child(BASELINE, split)
            print(f"  json.load of both files:      {float(seconds):6.1f} s (no Episode made), peak RSS "
                  f"{int(rss) / 2 ** 20:5.0f} MiB")
        if count in args.plan:
            recipe = plan_recipe(split)
            trees = [("plan_build", ROOT)] + ([("plan_build before", args.plan_before)] if args.plan_before else [])
            for label, tree in trees:
                out, seen, _ = on_pty([sys.executable, "-c", PLAN, str(recipe)], tree)
                planned, shards, seconds, rss = out.split()
                assert int(planned) == count, (planned, count)
                print(f"  {label + ':':<29s} {float(seconds):6.1f} s, {count / float(seconds):7.0f} episodes/s, "
                      f"peak RSS {int(rss) / 2 ** 20:5.0f} MiB, {shards} shards, first progress output "
                      f"{shown(seen.get('output'))}")
            for label, tree in [(label.replace("plan_build", "dataforge build"), tree) for label, tree in trees]:
                _, seen, _ = on_pty([sys.executable, "-m", "dataforge.cli", "build", str(recipe), "--overwrite"],
                                    tree, until=PLAN_BAR if tree == ROOT else b"")
                print(f"  {label + ':':<29s} first output {shown(seen.get('output'))} after its start, planning "
                      f"bar {shown(seen.get('plan bar'))}")
        if count in args.build:
            markers = {"output": b"", "plan bar": PLAN_BAR, "shards bar": b"plan: shards", "first samples": BUILD_BAR}
            _, seen, peak = on_pty([sys.executable, "-m", "dataforge.cli", "build", str(build_recipe(split)),
                                    "--overwrite"], ROOT, until=BUILD_BAR, linger_s=args.build_seconds,
                                   markers=markers, sampler=True)
            print(f"  dataforge build ({BUILD_PX} px, 2 workers): first output {shown(seen.get('output'))}, planning "
                  f"bar {shown(seen.get('plan bar'))}, shards cut from {shown(seen.get('shards bar'))}, first "
                  f"samples counted {shown(seen.get('first samples'))}; interrupted {args.build_seconds:.0f} s "
                  f"later: peak RSS of one process {peak.process_rss / 2 ** 20:.0f} MiB, of the tree "
                  f"{peak.tree_rss / 2 ** 20:.0f} MiB ({peak.processes} processes), PSS {peak.tree_pss / 2 ** 20:.0f} MiB")


if __name__ == "__main__":
    main()
