"""The examples/ folder: a plain-pyarrow reader script, a PyTorch Dataset, a custom trajectory reader and a
DAgger loop."""
import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow.dataset as ds
import pyarrow.parquet as pq
import pytest

from dataforge.depth import DepthEncoding, decode_rgb
from dataforge.description import DatasetDescription
from dataforge.errors import InputError
from dataforge.images import decode_image
from dataforge.trajectories import read_episodes

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def load_example(name):
    spec = importlib.util.spec_from_file_location(f"example_{name}", EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def info_of(dataset_dir):
    return json.loads((dataset_dir / "meta" / "info.json").read_text())


# ---------------------------------------------------------------- read_with_pyarrow.py

def test_read_with_pyarrow_script_prints_counts_actions_and_depth(eco_waypoints):
    dataset_dir, _ = eco_waypoints
    run = subprocess.run([sys.executable, str(EXAMPLES / "read_with_pyarrow.py"), str(dataset_dir), "--episode", "3"],
                         capture_output=True, text=True, check=True)
    lines = run.stdout.splitlines()
    steps = ds.dataset(dataset_dir / "data" / "steps").to_table(columns=["split", "episode_id", "actions_text"])
    val_rows = steps.filter(ds.field("split") == "val")
    assert lines[0] == f"{steps.num_rows} step rows in 2 files"
    assert f"  split val: {val_rows.num_rows} rows" in lines
    assert f"episode 3: {val_rows.num_rows} steps" in lines
    assert f"  step 0: next {val_rows['actions_text'][0].as_py()}" in lines
    assert lines[-1].startswith("step 0 front depth: centre ")


def test_depth_metres_matches_dataforge_decoding(eco_cubemap, eco_equirect):
    example = load_example("read_with_pyarrow")
    for dataset_dir in (eco_cubemap, eco_equirect):
        encoding = info_of(dataset_dir)["depth_encoding"]
        row = example.open_table(dataset_dir).head(1, columns=["pano_depth"]).to_pylist()[0]
        for face in row["pano_depth"]:
            colours = example.decode_rgb(face)
            expected = decode_rgb(decode_image(face["bytes"]), DepthEncoding.from_dict(encoding))
            np.testing.assert_allclose(example.depth_metres(colours, encoding), expected, rtol=1e-6)
            assert expected.min() > 0  # the demo house is closed: every ray hits


# ---------------------------------------------------------------- torch_dataset.py

def test_torch_dataset_yields_prompt_images_target_per_task(eco_cubemap, eco_equirect):
    torch = pytest.importorskip("torch")
    example = load_example("torch_dataset")
    action = example.TaskDataset(eco_cubemap, "action")
    steps = ds.dataset(eco_cubemap / "data" / "steps").to_table(columns=["history_steps", "actions_text"])
    assert len(action) == steps.num_rows  # one prompt (with the instruction) per row
    prompt, images, target = action[10]
    assert images.dtype == torch.uint8 and images.shape == (len(steps["history_steps"][10]) + 1, 3, 36, 48)
    assert prompt.count("<image>") == images.shape[0] and target == steps["actions_text"][10].as_py()

    pano = example.TaskDataset(eco_cubemap, "next_pano_depth", with_instruction=False)
    assert len(pano) == steps.num_rows and "Your instruction" not in pano[0][0]
    assert pano[0][2].shape == (4, 3, 40, 40)
    assert len(example.TaskDataset(eco_cubemap, "pano_rgb")) == 2 * steps.num_rows  # with and without

    reasoning = example.TaskDataset(eco_cubemap, "instruction_reasoning")
    prompt, frames, instruction = reasoning[0]
    assert prompt.count("<image>") == frames.shape[0] == 4 and instruction.startswith(("Walk", "Exit", "Go", "Leave"))

    # history stored as references reads back the same frames as embedded history
    referenced = example.TaskDataset(eco_equirect, "action")
    assert torch.equal(referenced[10][1], action[10][1])
    assert referenced[len(referenced) - 1][1].shape[0] == 5
    order = action.row_group_order(seed=1)
    assert sorted(order) == list(range(len(action))) and order != list(range(len(action)))
    batches = list(torch.utils.data.DataLoader(pano, batch_size=None, sampler=pano.row_group_order()))
    assert len(batches) == len(pano)
    with pytest.raises(ValueError, match="no task"):
        example.TaskDataset(eco_cubemap, "flying")


def test_torch_dataset_finds_the_image_columns_that_the_description_derives(eco_cubemap):
    pytest.importorskip("torch")
    example = load_example("torch_dataset")
    description = DatasetDescription.read(eco_cubemap)
    for name, table in info_of(eco_cubemap)["tables"].items():
        found = tuple(column for column, feature in table["features"].items() if example.holds_images(feature))
        assert set(found) == set(description.tables[name].image_columns)
    assert set(description.tables["steps"].image_columns) >= {"rgb", "history", "pano_rgb", "next_pano_depth"}
    assert description.tables["reasoning"].image_columns == ("frames",)


# ---------------------------------------------------------------- waypoints_reader.py (a custom reader)

def test_custom_reader_builds_a_dataset_end_to_end(eco_waypoints):
    dataset_dir, recipe = eco_waypoints
    assert dataset_dir == recipe.parent / "out"  # output.dir is relative to the recipe, not the cwd
    manifest = json.loads((dataset_dir / "meta" / "manifest.json").read_text())
    assert [s["scene_id"] for s in manifest["shards"]] == ["copy/house_copy/house_copy.glb", "demo/house_0/house_0.glb"]
    steps = ds.dataset(dataset_dir / "data" / "steps").to_table(
        columns=["source", "split", "episode_id", "step", "position", "actions"]).to_pylist()
    assert {r["source"] for r in steps} == {"follower"}
    assert {(r["episode_id"], r["split"]) for r in steps} == {("1", "train"), ("2", "train"), ("3", "val"),
                                                             ("4", "train")}
    waypoints = {}
    with open(recipe.parent / "paths.csv") as f:
        for line in f.readlines()[1:]:
            episode_id, points = line.split(",")[0], line.rsplit(",", 1)[1]
            waypoints[episode_id] = np.array([[float(v) for v in p.split()] for p in points.strip().split(";")])
    for episode_id, points in waypoints.items():
        rows = sorted((r for r in steps if r["episode_id"] == episode_id), key=lambda r: r["step"])
        np.testing.assert_allclose(rows[0]["position"], points[0], atol=1e-9)
        last = np.asarray(rows[-1]["position"])
        assert rows[-1]["actions"][0]["kind"] == "stop"
        assert np.hypot(*(last - points[-1])[[0, 2]]) < 0.25  # the follower stops within a step of the goal


def test_custom_reader_names_the_file_line_and_column_of_a_bad_row(tmp_path, monkeypatch):
    monkeypatch.syspath_prepend(str(EXAMPLES))
    paths = tmp_path / "paths.csv"
    paths.write_text("episode_id,split,scene_id,instruction,waypoints\n"
                     "a,,s.glb,go,0 0 0; 1 0 0\n"
                     "b,,s.glb,go,0 0 0; one 0 0\n")
    episodes = read_episodes("waypoints_reader:read_waypoints", paths, split="val_seen")
    first = next(episodes)
    assert (first.episode_id, first.split, first.actions[-1]) == ("a", "val_seen", 0)
    with pytest.raises(InputError) as err:
        next(episodes)
    assert (err.value.file, err.value.field) == (str(paths), "line 3 (episode_id=b).waypoints")
    paths.write_text("episode_id,scene_id,waypoints\n")
    with pytest.raises(InputError, match="missing column.*split, instruction"):
        list(read_episodes("waypoints_reader:read_waypoints", paths))


# ---------------------------------------------------------------- dagger_loop.py

def test_dagger_loop_trains_a_policy_and_prints_the_metrics_of_each_round(tmp_path, eco_cache, monkeypatch, capsys):
    pytest.importorskip("torch")
    monkeypatch.setenv("DATAFORGE_CACHE", str(eco_cache))
    example = load_example("dagger_loop")
    results = example.main(["--out", str(tmp_path), "--episodes", "2", "--rounds", "2", "--epochs", "1"])
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("round 0: ") and "expert samples from 2 episodes" in lines[0]
    assert [line.split(":")[0] for line in lines[1:]] == ["round 1", "round 2"]
    for round_index, metrics in enumerate(results, 1):
        assert metrics["rollouts"] == 2 and metrics["policy_calls"] > 0  # beta 0.5, 0.25: the policy drove
        assert f"beta {0.5 ** round_index:.3f}" in lines[round_index]
        assert f"success {metrics['success']:.2f}, spl {metrics['spl']:.2f}" in lines[round_index]
        rows = pq.read_table(tmp_path / f"round{round_index}" / "data" / "rollouts").to_pylist()
        assert {row["round"] for row in rows} == {round_index} and {row["policy"] for row in rows} == {"tiny_cnn"}
