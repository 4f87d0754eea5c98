"""`dataforge export`: each format loaded with the reading logic of the project that trains on it.

LeRobot's own package pins torch < 2.11 and pulls torchvision, torchcodec, diffusers and wandb, and NaVILA and
StreamVLN are not packages: their readers' logic is reproduced here, each function naming the file and commit
it follows, and only the parts that decide which files, frames, actions and texts a sample gets.
"""
import json
import os
import re
import sys
from pathlib import Path

import numpy as np
import pytest

from build_helpers import run_cli
from dataforge.exports import ENTRY_POINT_GROUP, available_exporters, export, register_exporter
from dataforge.images import decode_image
from export_helpers import folder_bytes, primitive_actions, table_rows

STEP_COLUMNS = ["sample_id", "split", "episode_id", "scene_id", "instruction", "step", "rgb", "position", "yaw",
                "actions"]


@pytest.fixture(scope="module")
def steps(eco_cubemap):
    """The steps of ``eco_cubemap`` as plain rows."""
    return table_rows(eco_cubemap, "steps", STEP_COLUMNS)


# ---------------------------------------------------------------------------------------------------------
# LeRobot v3.0
def lerobot_load(root: Path, cache_dir: Path):
    """What ``LeRobotDataset(repo_id, root=root)`` loads, following huggingface/lerobot v0.4.4
    (8fff0fde7c79f23a93d845d1a50e985de01f8b8a) src/lerobot/datasets/lerobot_dataset.py
    ``LeRobotDatasetMetadata.load_metadata`` and ``LeRobotDataset.load_hf_dataset``, with utils.py
    ``load_info``, ``load_tasks``, ``load_episodes``, ``load_stats``, ``load_nested_dataset`` and
    ``get_hf_features_from_features``: (info, tasks, episodes, stats, hf_dataset)."""
    import datasets
    import pandas as pd

    info = json.loads((root / "meta/info.json").read_text())
    for ft in info["features"].values():
        ft["shape"] = tuple(ft["shape"])
    assert info["codebase_version"] == "v3.0"  # check_version_compatibility against CODEBASE_VERSION
    tasks = pd.read_parquet(root / "meta/tasks.parquet")
    episodes = datasets.Dataset.from_parquet(sorted(str(p) for p in (root / "meta/episodes").glob("*/*.parquet")),
                                             cache_dir=str(cache_dir))
    episodes = episodes.select_columns([key for key in episodes.features if not key.startswith("stats/")])
    stats = json.loads((root / "meta/stats.json").read_text())
    stats = {key: {stat: np.array(value) for stat, value in s.items()} for key, s in stats.items()}
    features = {}
    for key, ft in info["features"].items():
        if ft["dtype"] == "image":
            features[key] = datasets.Image()
        elif ft["shape"] == (1,):
            features[key] = datasets.Value(dtype=ft["dtype"])
        else:
            features[key] = datasets.Sequence(length=ft["shape"][0], feature=datasets.Value(dtype=ft["dtype"]))
    hf = datasets.Dataset.from_parquet(sorted(str(p) for p in (root / "data").glob("*/*.parquet")),
                                       features=datasets.Features(features), cache_dir=str(cache_dir))
    return info, tasks, episodes, stats, hf


def lerobot_item(tasks, hf, index: int) -> dict:
    """``LeRobotDataset.__getitem__`` without delta timestamps or videos: the row, images as
    ``transforms.ToTensor`` makes them (utils.py ``hf_transform_to_torch``: (C, H, W) float in [0, 1]) and
    ``task`` = ``tasks.iloc[task_index].name``."""
    import PIL.Image

    item = dict(hf[index])
    for key, value in item.items():
        if isinstance(value, PIL.Image.Image):
            item[key] = np.asarray(value.convert("RGB"), np.float32).transpose(2, 0, 1) / 255.0
    item["task"] = tasks.iloc[item["task_index"]].name
    return item


def test_lerobot_export_loads_as_lerobot_reads_it(eco_cubemap, steps, tmp_path):
    out = tmp_path / "lerobot"
    summary = export(eco_cubemap, "lerobot", out, progress=False)
    info, tasks, episodes, stats, hf = lerobot_load(out, tmp_path / "hf_cache")

    assert len(hf) == info["total_frames"] == len(steps) and summary.startswith("LeRobot v3.0 dataset")
    assert info["total_episodes"] == len(episodes) == len({r["episode_id"] for r in steps}) == 2
    for i, step in enumerate(steps):
        item = lerobot_item(tasks, hf, i)
        assert item["index"] == i and item["frame_index"] == step["step"] == item["timestamp"] * info["fps"]
        assert item["task"] == step["instruction"]
        episode = episodes[item["episode_index"]]
        assert episode["episode_id"] == step["episode_id"] and step["instruction"] in episode["tasks"]
        assert episode["dataset_from_index"] <= i < episode["dataset_to_index"]
        assert np.allclose(item["observation.images.rgb"], decode_image(step["rgb"]["bytes"]).transpose(2, 0, 1) / 255)
        assert np.allclose(item["observation.state"], [*step["position"], step["yaw"]], atol=1e-6)
        label = step["actions"][0]
        assert item["action"] == {"stop": 0, "forward": 1, "left": 2, "right": 3}[label["kind"]]
        assert info["features"]["action"]["labels"][item["action"]] == label["kind"]
        assert item["action.amount"] == (label["amount"] or 0.0)
    assert info["splits"] == {"demo": "0:2"}
    assert info["features"]["action"]["dtype"] == "int64" and hf.features["action"].dtype == "int64"
    assert info["features"]["observation.images.rgb"]["shape"] == (36, 48, 3)

    pixels = np.stack([decode_image(s["rgb"]["bytes"]) for s in steps]) / 255.0
    image_stats = stats["observation.images.rgb"]
    assert image_stats["mean"].shape == (3, 1, 1) and image_stats["count"].tolist() == [len(steps)]
    assert np.allclose(image_stats["mean"].ravel(), pixels.mean((0, 1, 2)))
    assert np.allclose(image_stats["std"].ravel(), pixels.std((0, 1, 2)))
    assert np.allclose(image_stats["q50"].ravel(), np.quantile(pixels.reshape(-1, 3), 0.5, axis=0))
    assert np.allclose(image_stats["q01"].ravel(), np.quantile(pixels.reshape(-1, 3), 0.01, axis=0))
    assert stats["frame_index"]["max"].tolist() == [max(s["step"] for s in steps)]


# ---------------------------------------------------------------------------------------------------------
# NaVILA
def navila_frames(frames: list, num_frames: int = 8) -> list:
    """AnjieCheng/NaVILA 76b98f233dd0fff05dfcd69435eec6740febff9d llava/mm_utils.py ``vlnce_frame_sampling``:
    fewer than ``num_frames`` frames are padded with black images (None here) at the front; the last frame is
    the current one, the others sampled uniformly."""
    frames = list(frames)
    while len(frames) < num_frames:
        frames.insert(0, None)
    indices = np.linspace(0, len(frames) - 1, num=num_frames - 1, endpoint=False, dtype=int)
    return [frames[i] for i in indices] + [frames[-1]]


def navila_action(answer: str) -> tuple[int, int | None]:
    """The action id and amount that NaVILA's evaluation (evaluation/vlnce_baselines/navila_trainer.py, same
    commit) reads from a model's answer."""
    patterns = {0: r"\bstop\b", 1: r"\bis move forward\b", 2: r"\bis turn left\b", 3: r"\bis turn right\b"}
    action = next(a for a, p in patterns.items() if re.search(p, answer, re.IGNORECASE))
    amount = {1: r"move forward (\d+) cm", 2: r"turn left (\d+) degree", 3: r"turn right (\d+) degree"}.get(action)
    return action, int(re.search(amount, answer).group(1)) if amount else None


def test_navila_export_loads_as_lazy_vlnce_dataset_reads_it(eco_cubemap, steps, tmp_path):
    out = tmp_path / "navila"
    export(eco_cubemap, "navila", out, progress=False)
    # LazyVLNCEDataset (llava/data/dataset.py, same commit): data_path a JSON list, image_folder the frames' root
    image_folder = out / "demo"
    records = json.loads((image_folder / "annotations.json").read_text())

    assert len(records) == len(steps)
    by_id = {s["sample_id"]: s for s in steps}
    for record in records:
        step = by_id[record["sample_id"]]
        assert "frames" in record and "video_id" in record  # the keys that make a record a VLN-CE sample
        paths = [os.path.join(image_folder, frame) for frame in record["frames"]]
        episode = [by_id[f"demo/{step['episode_id']}/{t}"] for t in range(step["step"] + 1)]
        assert [Path(p).read_bytes() for p in paths] == [s["rgb"]["bytes"] for s in episode]
        sampled = navila_frames(paths)
        assert Path(sampled[-1]).read_bytes() == step["rgb"]["bytes"]  # the current observation, last
        assert record["q"] == step["instruction"]
        label = step["actions"][0]
        action, amount = navila_action(record["a"])
        assert action == {"stop": 0, "forward": 1, "left": 2, "right": 3}[label["kind"]]
        assert amount == (None if label["kind"] == "stop" else round(label["amount"]))
        assert [c["from"] for c in record["conversations"]] == ["human", "gpt"]
    assert records[-1]["a"] == "The next action is stop."


# ---------------------------------------------------------------------------------------------------------
# StreamVLN
def streamvln_samples(video_folder: Path, num_frames: int, num_history: int, num_future_steps: int) -> list[dict]:
    """What InternRobotics/StreamVLN e48f6ff7e9201d93aae003e8f64b04c00cec13bc
    streamvln/dataset/vln_action_dataset.py ``VLNActionDataset`` makes of ``video_folder`` (remove_init_turns
    off): per sample its history and current frame files, the time ids and the actions it is trained on."""
    nav_data = json.loads((video_folder / "annotations.json").read_text())
    for item in nav_data:
        item["video"] = os.path.join(video_folder, item["video"])
    data_list = []
    for ep_id, item in enumerate(nav_data):
        actions_len = len(item["actions"])
        if actions_len < 4:
            continue
        for ins_id in range(len(item["instructions"])):
            for n in range(actions_len // num_frames + 1):
                if n * num_frames != actions_len:
                    data_list.append((ep_id, ins_id, n * num_frames))
    samples = []
    for ep_id, ins_id, start_idx in data_list:
        data = nav_data[ep_id]
        video_frames = sorted(os.listdir(os.path.join(data["video"], "rgb")))
        actions = data["actions"][1:] + [0]
        time_ids = np.arange(start_idx, min(start_idx + num_frames, len(actions)))
        sample_step_ids = np.arange(time_ids[0], time_ids[-1] + 1, num_future_steps, dtype=np.int32)
        history_step_ids = (np.arange(0, time_ids[0], max(time_ids[0] // num_history, 1)) if time_ids[0] != 0
                            else np.array([], int))
        samples.append({
            "video": data["video"], "instruction": data["instructions"][ins_id], "time_ids": time_ids.tolist(),
            "actions": np.array(actions)[time_ids].tolist(),
            "frames": [os.path.join(data["video"], "rgb", video_frames[i]) for i in sample_step_ids],
            "history": [os.path.join(data["video"], "rgb", video_frames[i]) for i in history_step_ids]})
    return samples


def test_streamvln_export_loads_as_vln_action_dataset_reads_it(eco_frames, steps, tmp_path):
    frames = table_rows(eco_frames, "frames", ["episode_id", "frame_index", "action", "rgb"])
    out = tmp_path / "streamvln"
    summary = export(eco_frames, "streamvln", out, progress=False)
    samples = streamvln_samples(out / "demo", num_frames=8, num_history=3, num_future_steps=4)

    assert summary == f"2 StreamVLN episodes in 1 split(s) (demo), {len(frames)} frames"
    for episode_id in ("1", "2"):
        mine = [f for f in frames if f["episode_id"] == episode_id]
        merged = [s for s in steps if s["episode_id"] == episode_id]  # eco_cubemap: the same episodes, merged
        video = str(out / "demo" / f"images/house_0_demo_{int(episode_id):06d}")
        of_video = [s for s in samples if s["video"] == video]
        # every primitive is trained on once, in order, the final stop last: the merged steps' primitives
        primitives = primitive_actions([s["actions"][0] for s in merged])
        assert sum((s["actions"] for s in of_video), []) == primitives + [0]
        assert sum((s["time_ids"] for s in of_video), []) == list(range(len(mine))) == list(range(len(primitives) + 1))
        for sample in of_video:
            for path in sample["frames"] + sample["history"]:
                index = int(Path(path).stem) - 1  # 1-based file names
                assert Path(path).read_bytes() == mine[index]["rgb"]["bytes"]
            assert [int(Path(p).stem) - 1 for p in sample["frames"]] == sample["time_ids"][::4]
            assert sample["instruction"] == merged[0]["instruction"]
        later = of_video[1]
        assert later["history"] and all(int(Path(p).stem) - 1 < later["time_ids"][0] for p in later["history"])
        # merged step t is seen at the frame after the primitives of steps 0..t-1: the same render
        video_files = sorted(os.listdir(os.path.join(video, "rgb")))
        labels = [s["actions"][0] for s in merged]
        for t, step in enumerate(merged):
            start = len(primitive_actions(labels[:t]))
            assert Path(video, "rgb", video_files[start]).read_bytes() == step["rgb"]["bytes"]


def test_lerobot_export_has_a_frame_per_primitive_action_where_the_build_has_table_frames(eco_merged_frames,
                                                                                        tmp_path, capsys):
    frames = table_rows(eco_merged_frames, "frames", ["episode_id", "frame_index", "action", "position",
                                                      "rotation", "rgb", "depth_mm", "instruction"])
    code, _, out = run_cli(capsys, "-q", "export", eco_merged_frames, "--to", "lerobot", tmp_path / "lerobot",
                           "--fps", "5")
    info, tasks, episodes, stats, hf = lerobot_load(tmp_path / "lerobot", tmp_path / "hf_cache")

    assert code == 0 and "one per primitive action" in out
    assert len(hf) == info["total_frames"] == len(frames) and info["fps"] == 5
    assert info["features"]["action"]["labels"][:4] == ["stop", "forward", "left", "right"]
    assert "action.amount" not in info["features"]
    assert info["features"]["observation.images.depth"]["dtype"] == "image"
    for i, frame in enumerate(frames):
        item = lerobot_item(tasks, hf, i)
        assert item["frame_index"] == frame["frame_index"] and item["timestamp"] == pytest.approx(frame["frame_index"] / 5)
        nxt = frames[i + 1] if i + 1 < len(frames) else None
        # the primitive taken at this frame is the one that led to the next frame; the last frame's is stop
        taken = nxt["action"] if nxt is not None and nxt["episode_id"] == frame["episode_id"] else 0
        assert item["action"] == taken and isinstance(item["action"], int)
        assert np.allclose(item["observation.state"][:3], frame["position"], atol=1e-6)
        assert np.allclose(item["observation.images.rgb"], decode_image(frame["rgb"]["bytes"]).transpose(2, 0, 1) / 255)
        depth = np.asarray(hf[i]["observation.images.depth"])
        assert depth.shape == (36, 48) and np.array_equal(depth, decode_image(frame["depth_mm"]["bytes"]))
    ends = [i for i, f in enumerate(frames) if i + 1 == len(frames) or frames[i + 1]["episode_id"] != f["episode_id"]]
    assert [hf[i]["action"] for i in ends] == [0, 0]
    assert sorted(set(hf["action"])) == [0, 1, 2, 3]
    # the depth is the scene's, in millimetres: metres in the sensor's range, 0 only where no surface was hit
    all_depth = np.stack([decode_image(f["depth_mm"]["bytes"]) for f in frames])
    assert all_depth.dtype == np.uint16 and 100 < np.median(all_depth[all_depth > 0]) < 20_000


def test_navila_history_is_a_frame_after_every_primitive_action(eco_merged_frames, tmp_path):
    steps = table_rows(eco_merged_frames, "steps", ["sample_id", "episode_id", "step", "actions"])
    frames = table_rows(eco_merged_frames, "frames", ["episode_id", "frame_index", "step", "rgb"])
    export(eco_merged_frames, "navila", tmp_path / "navila", progress=False)
    image_folder = tmp_path / "navila" / "demo"
    records = json.loads((image_folder / "annotations.json").read_text())

    assert [r["sample_id"] for r in records] == [s["sample_id"] for s in steps]
    for record, step in zip(records, steps):
        mine = [f for f in frames if f["episode_id"] == step["episode_id"]]
        start = min(f["frame_index"] for f in mine if f["step"] == step["step"])  # where the merged step begins
        labels = [s["actions"][0] for s in steps if s["episode_id"] == step["episode_id"]][:step["step"]]
        assert start == len(primitive_actions(labels))  # the primitives of the steps before it
        assert [Path(image_folder, p).read_bytes() for p in record["frames"]] == \
            [f["rgb"]["bytes"] for f in mine[:start + 1]]
        assert record["image"] == record["frames"][-1]
    # LazyVLNCEDataset.lengths / modality_lengths (llava/data/dataset.py, same commit): multimodal records
    lengths = [sum(len(c["value"].split()) for c in r["conversations"]) + (128 if "image" in r else 0) for r in records]
    modality = [sum(len(c["value"].split()) for c in r["conversations"]) * (1 if "image" in r else -1)
                for r in records]
    assert all(length > 128 for length in lengths) and all(m > 0 for m in modality)
    assert len(records[-1]["frames"]) == sum(f["episode_id"] == steps[-1]["episode_id"] for f in frames)


def test_rows_at_every_frame_export_a_sample_per_frame(eco_frames, tmp_path):
    rows = table_rows(eco_frames, "steps", ["sample_id", "episode_id", "frame_index", "rgb"])
    export(eco_frames, "navila", tmp_path / "navila", progress=False)
    export(eco_frames, "lerobot", tmp_path / "lerobot", progress=False)

    records = json.loads((tmp_path / "navila" / "demo" / "annotations.json").read_text())
    assert [r["sample_id"] for r in records] == [r["sample_id"] for r in rows]
    assert all(len(r["frames"]) == row["frame_index"] + 1 for r, row in zip(records, rows))
    info, tasks, episodes, _, hf = lerobot_load(tmp_path / "lerobot", tmp_path / "hf_cache")
    assert hf["frame_index"] == [r["frame_index"] for r in rows] and info["total_frames"] == len(rows)


def test_streamvln_refuses_a_build_without_frames(eco_cubemap, tmp_path, capsys):
    code, err, _ = run_cli(capsys, "export", eco_cubemap, "--to", "streamvln", tmp_path / "out")
    assert code == 2 and len(err) == 1
    assert err == [f"dataforge: error: {eco_cubemap / 'meta/info.json'}: tables.frames: dataset 'demo' has no "
                   "frame per primitive action, which StreamVLN trains on; rebuild it with "
                   "`output: {frames_table: true}` in the recipe"]
    assert sorted(os.listdir(tmp_path)) == []  # nothing left, not even the hidden temporary folder


def test_recovery_rollouts_export_to_streamvln_beside_their_episodes(eco_small, eco_cache, tmp_path, capsys,
                                                                      monkeypatch):
    from dataforge.builder import build
    from dataforge.recipe import load_recipe

    monkeypatch.setenv("DATAFORGE_CACHE", str(eco_cache))
    overrides = {**eco_small, "inputs.limit": 1, "output.frames_table": True, "panorama.enabled": False,
                 "tasks": ["action"], "recovery.enabled": True, "recovery.rollouts": 2}
    build(load_recipe(Path(__file__).resolve().parents[1] / "recipes" / "demo.yaml").with_overrides(
        out=tmp_path / "dataset", overrides=overrides), progress=False)
    frames = table_rows(tmp_path / "dataset", "frames", ["episode_id", "frame_index", "action"])
    code, err, _ = run_cli(capsys, "-q", "export", tmp_path / "dataset", "--to", "streamvln", tmp_path / "out")

    assert code == 0, err
    videos = {a["video"]: a for a in json.loads((tmp_path / "out" / "demo" / "annotations.json").read_text())}
    assert sorted(videos) == ["images/house_0_demo_000001", "images/house_0_demo_000001_r0",
                              "images/house_0_demo_000001_r1"]
    for video, episode_id in (("images/house_0_demo_000001_r0", "1-r0"), ("images/house_0_demo_000001_r1", "1-r1")):
        assert videos[video]["id"] == 1
        assert videos[video]["actions"] == [f["action"] for f in frames if f["episode_id"] == episode_id]
        assert len(os.listdir(tmp_path / "out" / "demo" / video / "rgb")) == len(videos[video]["actions"])


def test_each_split_is_a_lerobot_split_and_a_navila_folder(eco_waypoints, tmp_path):
    dataset, _ = eco_waypoints
    rows = table_rows(dataset, "steps", ["split", "episode_id"])
    export(dataset, "lerobot", tmp_path / "lerobot", progress=False)
    export(dataset, "navila", tmp_path / "navila", progress=False)

    info, _, episodes, _, _ = lerobot_load(tmp_path / "lerobot", tmp_path / "hf_cache")
    assert sorted((e["split"], e["episode_id"]) for e in episodes) == [("train", "1"), ("train", "2"),
                                                                       ("train", "4"), ("val", "3")]
    ranges = {split: range(*map(int, span.split(":"))) for split, span in info["splits"].items()}
    assert sorted(ranges) == ["train", "val"] and sum(len(r) for r in ranges.values()) == 4
    assert all(e["episode_index"] in ranges[e["split"]] for e in episodes)
    for split in ("train", "val"):
        records = json.loads((tmp_path / "navila" / split / "annotations.json").read_text())
        assert len(records) == sum(r["split"] == split for r in rows)


# ---------------------------------------------------------------------------------------------------------
# InternNav
def internnav_keys(dataset_path: Path) -> list[str]:
    """InternRobotics/InternNav e0fa33a8e0dabe5333788f0f59bd492a8c5a7a18 internnav/utils/lerobot_as_lmdb.py
    ``LerobotAsLmdb.get_all_keys``: ``<scene>_<chunk>_<episode>`` for each data/chunk-*/episode_*.parquet."""
    keys = []
    for scan in os.listdir(dataset_path):
        for scene_index in os.listdir(os.path.join(dataset_path, scan)):
            data_dir = os.path.join(dataset_path, scan, scene_index, "data")
            for chunk_dir in os.listdir(data_dir):
                if chunk_dir.startswith("chunk-"):
                    for file in os.listdir(os.path.join(data_dir, chunk_dir)):
                        if file.startswith("episode_") and file.endswith(".parquet"):
                            episode_idx = int(file.split("_")[1].split(".")[0])
                            keys.append("{}_{:03d}_{:06d}".format(scene_index, int(chunk_dir.split("-")[1]),
                                                                  episode_idx))
    return keys


def internnav_data(dataset_path: Path, key: str) -> dict:
    """``LerobotAsLmdb.get_data_by_key`` (same file and commit): the parquet's columns, the tasks of the
    episode's task range in episodes_stats.jsonl, the rgb and depth npy stacks."""
    import pandas as pd

    parts = key.split("_")
    scene_index, chunk_idx, episode_idx = "_".join(parts[:-2]), int(parts[-2]), int(parts[-1])
    dataset_name = next(dn for dn in os.listdir(dataset_path) if scene_index in os.listdir(dataset_path / dn))
    base = dataset_path / dataset_name / scene_index
    chunk = "chunk-{:03d}".format(chunk_idx)
    df = pd.read_parquet(base / "data" / chunk / "episode_{:06d}.parquet".format(episode_idx))
    task_min = task_max = 0
    for line in (base / "meta" / "episodes_stats.jsonl").read_text().splitlines():
        stats_data = json.loads(line.strip())
        if stats_data.get("episode_index") == episode_idx:
            task_min, task_max = stats_data["task_index"]["min"], stats_data["task_index"]["max"]
            break
    tasks = [json.loads(line) for line in (base / "meta" / "tasks.jsonl").read_text().splitlines()]
    episodes_in_json = [t for t in tasks if t.get("task_index") is not None and task_min <= t["task_index"] <= task_max]
    video = base / "videos" / chunk
    return {
        "camera": {k: np.array(df[f"observation.camera_{k}"].tolist()) for k in ("position", "orientation", "yaw")},
        "robot": {k: np.array(df[f"observation.robot_{k}"].tolist()) for k in ("position", "orientation", "yaw")},
        "progress": np.array(df["observation.progress"].tolist()), "step": np.array(df["observation.step"].tolist()),
        "action": df["observation.action"].tolist(), "episodes_in_json": episodes_in_json,
        "finish_status": episodes_in_json[-1].get("finish_status"),
        "rgb": np.load(video / "observation.images.rgb" / "episode_{:06d}.npy".format(episode_idx)),
        "depth": np.load(video / "observation.images.depth" / "episode_{:06d}.npy".format(episode_idx)),
    }


def test_internnav_export_reads_as_lerobot_as_lmdb_reads_it(eco_merged_frames, tmp_path, capsys):
    from dataforge.geometry import quaternion_to_yaw

    frames = table_rows(eco_merged_frames, "frames", ["episode_id", "scene_id", "instruction", "frame_index",
                                                      "action", "position", "rotation", "rgb", "depth_mm"])
    code, _, out = run_cli(capsys, "-q", "export", eco_merged_frames, "--to", "internnav", tmp_path / "inav")
    root = tmp_path / "inav" / "demo"  # one root per split, the dataset's folder in it
    keys = internnav_keys(root)

    assert code == 0 and out.startswith("InternNav (LeRobot v2.1 per scene): 2 episodes in 1 scene folder(s)")
    assert sorted(keys) == ["house_0_000_000000", "house_0_000_000001"]
    for key, episode_id in zip(sorted(keys), ("1", "2")):
        data = internnav_data(root, key)
        mine = [f for f in frames if f["episode_id"] == episode_id]
        assert data["finish_status"] == "success"
        assert [t["instruction_text"] for t in data["episodes_in_json"]] == [mine[0]["instruction"]]
        # CMALerobotDataset / base.py _create_new_data: gt_actions = action, prev_actions = [0] + action[:-1]
        gt_actions = np.array(data["action"])
        assert gt_actions.tolist() == [f["action"] for f in mine[1:]] + [0]
        assert np.concatenate([[0], gt_actions[:-1]]).tolist() == [0] + [f["action"] for f in mine[1:]]
        assert np.array_equal(data["rgb"], np.stack([decode_image(f["rgb"]["bytes"]) for f in mine]))
        depth = np.expand_dims(data["depth"], -1)  # [N, H, W] -> [N, H, W, 1], as _create_new_data does
        assert depth.shape == (len(mine), 36, 48, 1) and depth.dtype == np.float32
        assert np.allclose(data["depth"], np.stack([decode_image(f["depth_mm"]["bytes"]) for f in mine]) / 1000)
        assert np.allclose(data["robot"]["position"], [f["position"] for f in mine])
        assert np.allclose(data["camera"]["position"], [[x, y + 1.25, z] for x, y, z in (f["position"] for f in mine)])
        assert np.allclose(data["robot"]["yaw"], [quaternion_to_yaw(f["rotation"]) for f in mine])
        assert np.allclose(data["camera"]["orientation"], data["robot"]["orientation"])  # a level camera
        assert data["step"].tolist() == list(range(len(mine)))
        assert data["progress"][0] == 0 and data["progress"][-1] == 1 and np.all(np.diff(data["progress"]) > 0)


def test_internnav_refuses_a_build_without_depth(eco_frames, tmp_path, capsys):
    code, err, _ = run_cli(capsys, "export", eco_frames, "--to", "internnav", tmp_path / "out")
    assert code == 2 and err == [f"dataforge: error: {eco_frames / 'meta/info.json'}: tables.frames.features."
                                 "depth_mm: missing: InternNav reads a depth image per frame; rebuild with "
                                 "`depth: {raw_mm: true}`"]
    code, err, _ = run_cli(capsys, "export", eco_frames, "--to", "navila", tmp_path / "out", "--fps", "5")
    assert code == 2 and err == ["dataforge: error: --fps: the navila export takes no fps"]
    assert os.listdir(tmp_path) == []


# ---------------------------------------------------------------------------------------------------------
# What every export promises
@pytest.mark.parametrize("fmt, build", [("lerobot", "eco_cubemap"), ("navila", "eco_cubemap"),
                                        ("streamvln", "eco_frames"), ("internnav", "eco_merged_frames")])
def test_export_is_deterministic_and_refuses_an_existing_out(fmt, build, tmp_path, capsys, request):
    dataset = request.getfixturevalue(build)
    first, second = tmp_path / "a", tmp_path / "b"
    assert run_cli(capsys, "-q", "export", dataset, "--to", fmt, first)[0] == 0
    assert run_cli(capsys, "-q", "export", dataset, "--to", fmt, second)[0] == 0
    assert folder_bytes(first) == folder_bytes(second)

    code, err, _ = run_cli(capsys, "export", dataset, "--to", fmt, first)
    assert code == 2 and err == [f"dataforge: error: {first}: OUT: exists; pass --overwrite to replace it"]
    (first / "stale.txt").write_text("from before")
    assert run_cli(capsys, "-q", "export", dataset, "--to", fmt, first, "--overwrite")[0] == 0
    assert folder_bytes(first) == folder_bytes(second)
    assert sorted(os.listdir(tmp_path)) == ["a", "b"]


def test_export_refuses_an_out_inside_the_dataset_and_unknown_formats(eco_cubemap, tmp_path, capsys):
    code, err, _ = run_cli(capsys, "export", eco_cubemap, "--to", "lerobot", eco_cubemap / "lerobot")
    assert code == 2 and len(err) == 1 and "overlaps the dataset folder" in err[0]
    code, err, _ = run_cli(capsys, "export", eco_cubemap, "--to", "lerobot", eco_cubemap.parent, "--overwrite")
    assert code == 2 and "overlaps the dataset folder" in err[0] and (eco_cubemap / "meta/info.json").exists()
    with pytest.raises(SystemExit) as exit_:  # argparse's refusal of a value not among the choices
        run_cli(capsys, "export", eco_cubemap, "--to", "webdataset", tmp_path / "x")
    err = capsys.readouterr().err.splitlines()
    assert exit_.value.code == 2 and len(err) == 1 and "'lerobot', 'navila', 'streamvln'" in err[0]
    code, err, _ = run_cli(capsys, "export", tmp_path, "--to", "navila", tmp_path / "x")
    assert code == 2 and len(err) == 1 and "meta/info.json" in err[0]


def test_a_missing_step_is_a_one_line_error_naming_the_shard(eco_cubemap, tmp_path, capsys):
    import shutil

    import pyarrow.parquet as pq

    dataset = shutil.copytree(eco_cubemap, tmp_path / "dataset")
    (shard,) = sorted((dataset / "data" / "steps").glob("*.parquet"))
    table, recorded_bytes = pq.read_table(shard), shard.stat().st_size
    pq.write_table(table.filter(np.array(table.column("sample_id").to_pylist()) != "demo/1/5"), shard)
    for fmt in ("lerobot", "navila"):
        code, err, _ = run_cli(capsys, "export", dataset, "--to", fmt, tmp_path / fmt)
        # the rewritten shard no longer has the size its manifest records: refused before any row is read
        assert code == 2 and err == [f"dataforge: error: {dataset}/meta/manifest.json: shards[0].files.steps: "
                                     f"data/steps/{shard.name} is {shard.stat().st_size} bytes, the manifest says "
                                     f"{recorded_bytes}: the file is cut short or was replaced"]
    assert sorted(os.listdir(tmp_path)) == ["dataset"]


def test_a_failing_exporter_leaves_nothing(eco_cubemap, tmp_path, monkeypatch):
    monkeypatch.setattr("dataforge.exports._EXPORTERS.registered", {})  # registered for this test only

    def half_then_fail(dataset_dir, description, out_dir, progress):
        (out_dir / "part.json").write_text("{}")
        raise RuntimeError("disk full")

    register_exporter("failing", half_then_fail)
    with pytest.raises(RuntimeError):
        export(eco_cubemap, "failing", tmp_path / "deeper" / "out")
    assert os.listdir(tmp_path) == []


def test_an_exporter_plugin_is_found_by_its_entry_point(eco_cubemap, tmp_path, monkeypatch, capsys):
    site = tmp_path / "site"
    (site / "ids_export-1.0.dist-info").mkdir(parents=True)
    (site / "ids_export-1.0.dist-info" / "METADATA").write_text(
        "Metadata-Version: 2.1\nName: ids-export\nVersion: 1.0\n")
    (site / "ids_export-1.0.dist-info" / "entry_points.txt").write_text(
        f"[{ENTRY_POINT_GROUP}]\nids = ids_export:export\n")
    (site / "ids_export.py").write_text(
        "import pyarrow.parquet as pq\n"
        "def export(dataset_dir, description, out_dir, progress):\n"
        "    ids = [i for f in sorted(dataset_dir.glob(description.tables['steps'].path))\n"
        "           for i in pq.read_table(f, columns=['sample_id']).column(0).to_pylist()]\n"
        "    (out_dir / 'ids.txt').write_text('\\n'.join(ids))\n"
        "    return f'{len(ids)} ids'\n")
    monkeypatch.syspath_prepend(str(site))
    try:
        assert "ids" in available_exporters()
        code, _, out = run_cli(capsys, "export", eco_cubemap, "--to", "ids", tmp_path / "ids")
    finally:
        sys.modules.pop("ids_export", None)
    assert code == 0 and out.startswith("114 ids ->")
    assert (tmp_path / "ids" / "ids.txt").read_text().splitlines()[0] == "demo/1/0"


def test_internnav_camera_orientation_is_the_robot_heading_then_the_camera_pitch(eco_merged_frames, tmp_path):
    import dataclasses

    import pandas as pd
    from scipy.spatial.transform import Rotation

    from dataforge.description import DatasetDescription
    from dataforge.exports.internnav import export as internnav_export

    description = DatasetDescription.read(eco_merged_frames)
    camera = {**description.recipe["camera"], "pitch_deg": -30.0}  # a camera looking 30 degrees down
    tilted = dataclasses.replace(description, recipe={**description.recipe, "camera": camera})
    internnav_export(eco_merged_frames, tilted, tmp_path, False)
    df = pd.read_parquet(tmp_path / "demo" / "demo" / "house_0" / "data" / "chunk-000" / "episode_000000.parquet")
    robot, cam = (np.array(df[f"observation.{k}_orientation"].tolist()) for k in ("robot", "camera"))
    expected = (Rotation.from_quat(robot) * Rotation.from_euler("x", -30, degrees=True)).as_quat()
    assert np.allclose(np.abs(np.sum(cam * expected, axis=1)), 1.0)  # the same rotation (q and -q alike)
    forward = Rotation.from_quat(cam).apply([0.0, 0.0, -1.0])
    assert np.allclose(forward[:, 1], -0.5)  # looking down 30 degrees: sin(-30) of the view is vertical
