"""Building a dataset: what a build writes, reruns, output folders it refuses, the error policy, CLI errors."""
import fcntl
import json
import os
import shutil
from pathlib import Path

import pyarrow.dataset as ds
import pytest
import yaml

from dataforge import builder, scenes, storage
from dataforge.builder import build
from dataforge.planning import plan_build
from dataforge.errors import InputError
from dataforge.recipe import load_recipe
from dataforge.scenes import load_scene
from dataforge.validate import validate
from build_helpers import demo_cache, demo_split, r2r_recipe, run_cli, small_recipe, write_split  # noqa: F401

def test_build_writes_shards_that_pyarrow_reads_in_episode_and_step_order(tmp_path):
    summary = build(small_recipe(tmp_path), limit=3, progress=False)
    assert summary.episodes == 3 and summary.shards >= 2 and summary.shards_skipped_done == 0
    table = ds.dataset(tmp_path / "out" / "data" / "steps").to_table(columns=["episode_id", "step", "sample_id"])
    assert table.num_rows == summary.samples
    rows = list(zip(table.column("episode_id").to_pylist(), table.column("step").to_pylist()))
    assert rows == sorted(rows, key=lambda r: (int(r[0]), r[1]))  # demo episode ids count up from 1
    assert validate(tmp_path / "out", progress=False) == []


def test_a_finished_build_run_again_redoes_nothing(tmp_path):
    recipe = small_recipe(tmp_path)
    first = build(recipe, limit=2, progress=False)
    again = build(recipe, limit=2, progress=False)
    assert again.shards_skipped_done == again.shards == first.shards
    assert again.content_hash == first.content_hash


def test_a_folder_built_from_another_recipe_is_refused_unless_overwrite(tmp_path, capsys):
    recipe = small_recipe(tmp_path)
    assert run_cli(capsys, "-q", "build", recipe, "--limit", "1")[0] == 0
    linear = small_recipe(tmp_path, {"depth.encoding": "linear"})
    code, err, _ = run_cli(capsys, "-q", "build", linear, "--limit", "1")
    assert code == 2 and len(err) == 1
    assert f"{tmp_path / 'out'}: output.dir: holds a dataset of another recipe" in err[0] and "--overwrite" in err[0]
    code, _, out = run_cli(capsys, "-q", "build", linear, "--limit", "1", "--overwrite")
    assert code == 0 and json.loads((tmp_path / "out" / "meta" / "info.json").read_text())[
        "recipe"]["depth"]["encoding"] == "linear"


def test_a_folder_that_holds_no_build_is_never_written_to(tmp_path, capsys):
    (tmp_path / "out" / "data").mkdir(parents=True)
    (tmp_path / "out" / "data" / "mine.csv").write_text("precious")
    for extra in ([], ["--overwrite"]):
        code, err, _ = run_cli(capsys, "-q", "build", small_recipe(tmp_path), "--limit", "1", *extra)
        assert code == 2 and len(err) == 1 and "holds no dataforge build" in err[0]
    assert sorted(p.name for p in (tmp_path / "out").rglob("*")) == ["data", "mine.csv"]


def test_a_second_build_on_a_locked_folder_is_refused(tmp_path, monkeypatch):
    recipe = small_recipe(tmp_path)
    (tmp_path / "out").mkdir()
    monkeypatch.setattr(storage, "LOCK_WAIT_S", 0.2)
    fd = os.open(tmp_path / "out", os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)  # as a running build holds it
        with pytest.raises(InputError, match="another dataforge build is writing to this folder"):
            build(recipe, limit=1, progress=False)
    finally:
        os.close(fd)
    assert build(recipe, limit=1, progress=False).episodes == 1


def test_the_description_records_the_renderer_and_its_device(tmp_path):
    from dataforge.description import DatasetDescription

    out = build(small_recipe(tmp_path), limit=1, progress=False).out_dir
    renderer = DatasetDescription.read(out).renderer
    assert (renderer.name, renderer.devices) == ("raycast", ("open3d-embree cpu",))


def test_a_renderer_setting_typo_is_refused_before_any_episode_is_read(tmp_path, capsys, monkeypatch):
    from dataforge import inputs

    def no_reading(*args, **kwargs):
        raise AssertionError("episodes were read")

    monkeypatch.setattr(inputs, "read_inputs", no_reading)
    recipe = small_recipe(tmp_path, {"on_error": "skip", "renderer.settings": {"thraeds": 2}})
    code, err, _ = run_cli(capsys, "build", str(recipe))
    assert code == 2 and len(err) == 1
    assert err[0].startswith(f"dataforge: error: {recipe}: renderer.settings.thraeds: ")
    assert not (tmp_path / "out").exists()


def test_the_built_in_readers_get_the_recipes_action_space(tmp_path):
    plan = plan_build(load_recipe(small_recipe(tmp_path, {"actions.turn_step_deg": 30})))
    assert {e.turn_step_deg for p in plan.shards for e in p.episodes} == {30.0}


# ---------------------------------------------------------------- error policy: on_error stop | skip

@pytest.fixture
def flawed_recipe(tmp_path, scene_demo):
    """``flawed_recipe(on_error)``: a recipe of the first five demo episodes, three of them flawed: 2's scene
    does not exist, 3 has no ground truth, 4's scene mesh is broken (found only when it is rendered)."""
    scenes_root, episodes_dir = scene_demo
    scenes_copy = tmp_path / "scenes"
    shutil.copytree(scenes_root, scenes_copy)
    broken = scenes_copy / "demo" / "broken" / "broken.glb"
    broken.parent.mkdir()
    broken.write_bytes(b"glTF" + bytes(40))
    split, episodes, ground_truth = demo_split(episodes_dir, tmp_path)
    episodes["episodes"][1]["scene_id"] = "demo/nowhere/nowhere.glb"
    del ground_truth["3"]
    episodes["episodes"][3]["scene_id"] = "demo/broken/broken.glb"
    write_split(split, episodes, ground_truth)
    return lambda on_error: r2r_recipe(tmp_path, split, scenes_copy, {"inputs.limit": 5, "on_error": on_error})


def test_on_error_stop_ends_the_build_at_the_first_bad_episode_and_writes_nothing(flawed_recipe, capsys):
    recipe = flawed_recipe("stop")
    code, err, _ = run_cli(capsys, "build", recipe)
    assert code == 2 and len(err) == 1
    assert err[0].startswith("dataforge: error: ") and "episode 2.scene_id: no scene file for" in err[0]
    assert not (recipe.parent / "out").exists()


@pytest.mark.parametrize("scene_id", ["../outside/house.glb", "ABSOLUTE", "../../../../../../../../etc/passwd"])
def test_a_scene_id_that_leads_outside_the_scenes_root_is_refused(tmp_path, scene_demo, capsys, scene_id):
    scenes_root, episodes_dir = scene_demo
    split, episodes, ground_truth = demo_split(episodes_dir, tmp_path)
    house = tmp_path / "outside" / "house.glb"  # a sound mesh: only where it lies is wrong
    house.parent.mkdir()
    shutil.copy(scenes_root / episodes["episodes"][0]["scene_id"], house)
    (tmp_path / "scenes").mkdir()
    (tmp_path / "scenes" / "demo").symlink_to(scenes_root / "demo")  # a link inside the root is followed
    episodes["episodes"][1]["scene_id"] = str(house) if scene_id == "ABSOLUTE" else scene_id
    write_split(split, episodes, ground_truth)
    code, err, _ = run_cli(capsys, "-q", "build", r2r_recipe(tmp_path, split, tmp_path / "scenes", {"inputs.limit": 2}))
    assert code == 2 and len(err) == 1
    assert f"{tmp_path / 'scenes'}: episode 2.scene_id: scene " in err[0] and "leads outside the scenes root" in err[0]
    assert not (tmp_path / "out").exists()


def test_on_error_skip_lists_each_skipped_episode_with_its_reason(flawed_recipe, capsys):
    recipe = flawed_recipe("skip")
    out = recipe.parent / "out"
    code, _, stdout = run_cli(capsys, "build", recipe, "--workers", "2")
    assert code == 0 and "skipped 3 episodes" in stdout
    manifest = json.loads((out / "meta" / "manifest.json").read_text())
    reasons = {s["episode_id"]: s["reason"] for s in manifest["skipped_episodes"]}
    assert sorted(reasons) == ["2", "3", "4"]
    assert "episode 2.scene_id: no scene file for 'demo/nowhere/nowhere.glb'" in reasons["2"]
    assert "episode 3.actions: missing: no ground truth" in reasons["3"]
    assert reasons["4"].startswith(f"{recipe.parent / 'scenes' / 'demo' / 'broken' / 'broken.glb'}: mesh: ")
    assert sorted(e for s in manifest["shards"] for e in s["episodes"]) == ["1", "5"]
    assert validate(out, progress=False) == []  # every episode it holds is whole


def test_with_on_error_skip_a_scene_that_does_not_load_is_read_once_per_shard(tmp_path, scene_demo, monkeypatch):
    scenes_root, episodes_dir = scene_demo
    (tmp_path / "scenes").mkdir()
    (tmp_path / "scenes" / "broken.glb").write_bytes(b"glTF" + bytes(40))
    (tmp_path / "scenes" / "demo").symlink_to(scenes_root / "demo")
    split, episodes, ground_truth = demo_split(episodes_dir, tmp_path)
    for episode in episodes["episodes"][1:3]:
        episode["scene_id"] = "broken.glb"
    write_split(split, episodes, ground_truth)
    loads = []
    monkeypatch.setattr(scenes, "load_scene", lambda path, up_axis: loads.append(path) or load_scene(path, up_axis))
    recipe = r2r_recipe(tmp_path, split, tmp_path / "scenes", {"inputs.limit": 3, "on_error": "skip",
                                                              "output.shard_bytes": "1GB", "workers": 1})
    summary = build(recipe, progress=False)
    assert [s["episode_id"] for s in summary.skipped_episodes] == ["2", "3"] and summary.episodes == 1
    assert [Path(p).name for p in loads].count("broken.glb") == 1


def test_on_error_skip_with_every_episode_failing_is_an_error_not_an_empty_dataset(tmp_path, scene_demo, capsys):
    scenes_root, episodes_dir = scene_demo
    (tmp_path / "scenes").mkdir()
    (tmp_path / "scenes" / "broken.glb").write_bytes(b"glTF" + bytes(40))
    split, episodes, ground_truth = demo_split(episodes_dir, tmp_path)
    for episode in episodes["episodes"]:
        episode["scene_id"] = "broken.glb"
    write_split(split, episodes, ground_truth)
    recipe = r2r_recipe(tmp_path, split, tmp_path / "scenes", {"inputs.limit": 2, "on_error": "skip"})
    code, err, _ = run_cli(capsys, "build", recipe)
    assert code == 2 and len(err) == 1 and "inputs: every episode failed; the first:" in err[0]
    assert "broken.glb" in err[0] and not (tmp_path / "out").exists()


def test_on_error_skip_also_skips_episodes_that_the_reader_rejects(tmp_path, scene_demo, capsys):
    scenes_root, episodes_dir = scene_demo
    split, episodes, ground_truth = demo_split(episodes_dir, tmp_path)
    episodes["episodes"][1]["start_rotation"] = [0.0, 0.0, 0.0, 2.0]
    ground_truth["3"]["actions"][0] = 7
    write_split(split, episodes, ground_truth)
    recipe = r2r_recipe(tmp_path, split, scenes_root, {"inputs.limit": 3, "on_error": "skip"})
    summary = build(recipe, progress=False)
    assert [s["episode_id"] for s in summary.skipped_episodes] == ["2", "3"]
    assert "episodes[1] (episode_id=2).start_rotation" in summary.skipped_episodes[0]["reason"]
    assert "actions[0]" in summary.skipped_episodes[1]["reason"]
    assert summary.episodes == 3  # the limit counts the episodes that are read fine
    (tmp_path / "stop").mkdir()
    code, err, _ = run_cli(capsys, "build", r2r_recipe(tmp_path / "stop", split, scenes_root))
    assert code == 2 and len(err) == 1 and "episodes[1] (episode_id=2).start_rotation" in err[0]
    assert not (tmp_path / "stop" / "out").exists()


# ---------------------------------------------------------------- unexpected errors in the CLI

def test_an_unexpected_error_is_one_line_with_a_hint_and_v_shows_the_traceback(tmp_path, capsys, monkeypatch):
    def broken_build(*args, **kwargs):
        raise RuntimeError("renderer crashed\nwith a second line")

    monkeypatch.setattr(builder, "build", broken_build)
    code, err, _ = run_cli(capsys, "build", small_recipe(tmp_path))
    assert code == 1
    assert err == ["dataforge: error: RuntimeError: renderer crashed with a second line "
                   "(run with -v for the traceback)"]
    code, err, _ = run_cli(capsys, "build", small_recipe(tmp_path), "-v")
    assert code == 1 and err[0] == "Traceback (most recent call last):"
    assert err[-1] == "dataforge: error: RuntimeError: renderer crashed with a second line"


def test_a_resume_refuses_episode_files_that_changed_since_the_interrupted_build(tmp_path, scene_demo, capsys):
    scenes_root, episodes_dir = scene_demo
    split, episodes, ground_truth = demo_split(episodes_dir, tmp_path)
    recipe = r2r_recipe(tmp_path, split, scenes_root, {"inputs.limit": 2})
    assert run_cli(capsys, "build", recipe)[0] == 0
    episodes["episodes"][0]["instruction"]["instruction_text"] = "Walk somewhere else entirely."
    write_split(split, episodes, ground_truth)
    code, err, _ = run_cli(capsys, "build", recipe)
    assert code == 2 and len(err) == 1 and "inputs: the episode files changed" in err[0]
    assert run_cli(capsys, "build", recipe, "--overwrite")[0] == 0


def content_hash(stdout: str) -> str:
    return next(line.split()[-1] for line in stdout.splitlines() if line.startswith("content hash "))


@pytest.mark.slow
def test_a_scene_file_replaced_before_a_rerun_redoes_that_scenes_shards_only(tmp_path, scene_demo, capsys, caplog):
    from dataforge.synthetic import house_scene, make_house

    scenes_root, episodes_dir = scene_demo
    scenes_copy = tmp_path / "scenes"
    shutil.copytree(scenes_root, scenes_copy)
    second_scene = scenes_copy / "demo" / "second.glb"
    shutil.copy(next(scenes_copy.rglob("*.glb")), second_scene)  # the same house under another scene id
    split, episodes, ground_truth = demo_split(episodes_dir, tmp_path)
    episodes["episodes"][1]["scene_id"] = "demo/second.glb"
    write_split(split, episodes, ground_truth)
    recipe = r2r_recipe(tmp_path, split, scenes_copy, {"inputs.limit": 2})
    code, _, first = run_cli(capsys, "-q", "build", recipe)
    assert code == 0 and "in 2 shards (0 already done)" in first
    # replaced by the same house with a red ceiling (a crash could have come before); another house would put
    # the episode's poses inside its walls, which the build refuses
    repainted = house_scene(make_house(0))
    repainted.geometry["ceiling"].visual.material.baseColorFactor = (200, 40, 40, 255)
    second_scene.write_bytes(repainted.export(file_type="glb"))

    code, _, resumed = run_cli(capsys, "-q", "build", recipe)
    assert code == 0 and "in 2 shards (1 already done)" in resumed
    assert f"{second_scene}: the scene file changed since this folder was built; redoing its 1 shard(s)" in caplog.text
    code, _, fresh = run_cli(capsys, "-q", "build", recipe, "--out", tmp_path / "fresh")
    assert code == 0 and content_hash(resumed) == content_hash(fresh) != content_hash(first)
    recorded = json.loads((tmp_path / "out" / "meta" / "build.json").read_text())["scenes"]
    assert sorted(recorded) == ["demo/house_0/house_0.glb", "demo/second.glb"]
    assert recorded["demo/second.glb"]["bytes"] == second_scene.stat().st_size


def test_workers_take_shards_scene_by_scene_biggest_scene_and_shard_first():
    from dataforge.executors.scheduling import work_order
    from dataforge.planning import ShardPlan

    def plan(index, scene, steps):
        return ShardPlan(index, "demo", scene, Path(scene), [], steps)

    plans = [plan(0, "a", 30), plan(1, "a", 10), plan(2, "b", 50), plan(3, "c", 40), plan(4, "c", 35),
             plan(5, "c", 40)]
    # scene c has 115 steps, b 50, a 40; ties between equal shards go by index
    assert [p.index for p in work_order(plans)] == [3, 5, 4, 2, 0, 1]


@pytest.mark.slow
def test_several_splits_in_one_build_are_each_a_hugging_face_split(tmp_path, scene_demo):
    import dataforge
    from dataforge.description import DatasetDescription

    scenes_root, episodes_dir = scene_demo
    episodes = tmp_path / "episodes"
    for split in ("train", "val_seen"):  # the demo split copied under two names
        (episodes / split).mkdir(parents=True)
        for suffix in (".json.gz", "_gt.json.gz"):
            shutil.copy(episodes_dir / "demo" / f"demo{suffix}", episodes / split / f"{split}{suffix}")
    recipe = r2r_recipe(tmp_path, episodes, scenes_root, {"inputs.splits": ["train", "val_seen"],
                                                          "inputs.limit": 1, "license": "other"})
    build(recipe, progress=False)
    out = tmp_path / "out"
    assert validate(out, progress=False) == []
    steps = DatasetDescription.read(out).tables["steps"]
    assert list(steps.data_files) == ["train", "val_seen"]
    for split, files in steps.data_files.items():
        rows = ds.dataset([out / f for f in files]).to_table(columns=["split"]).column("split").to_pylist()
        assert rows and set(rows) == {split}
        assert len(dataforge.open(out, split=split)) == len(rows)

    header = yaml.safe_load((out / "README.md").read_text().split("---")[1])
    assert header["license"] == "other" and header["size_categories"] == ["n<1K"]
    steps_config = next(c for c in header["configs"] if c["config_name"] == "steps")
    assert [s["split"] for s in steps_config["data_files"]] == ["train", "val_seen"]
    features = {f["name"]: f for f in header["dataset_info"][0]["features"]}
    assert features["rgb"] == {"name": "rgb", "dtype": "image"} and features["history"]["sequence"] == "image"
    assert features["step"]["dtype"] == "int32"
    datasets = pytest.importorskip("datasets")
    val = datasets.load_dataset(str(out), "steps", split="val_seen")
    assert set(val["split"]) == {"val_seen"}


def _files(dataset: Path) -> dict[str, bytes]:
    return {str(path.relative_to(dataset)): path.read_bytes() for path in sorted((dataset / "data").rglob("*"))
            if path.is_file()}


def test_a_worker_killed_mid_build_is_one_line_and_the_same_command_resumes(tmp_path, monkeypatch, capsys):
    import signal

    from dataforge.executors import local

    def dying_run_part(variants, part, on_episode=None):   # runs in the forked workers
        if str(part.episodes[0].episode_id) == "1":
            os.kill(os.getpid(), signal.SIGKILL)
        return run_part(variants, part, on_episode)

    run_part = local.run_part
    recipe = small_recipe(tmp_path, {"inputs.synthetic.episodes": 3, "output.shard_bytes": "1GB", "camera.width": 32,
                                     "camera.height": 32, "panorama.face_size": 32})
    monkeypatch.setattr(local, "run_part", dying_run_part)
    code, err, _ = run_cli(capsys, "build", recipe, "--workers", "2")
    assert code == 1 and err == ["dataforge: error: WorkerLost: a worker process died (killed, e.g. by the "
                                 "out-of-memory killer); the shards finished so far are kept and the same command "
                                 "resumes (run with -v for the traceback)"]
    monkeypatch.setattr(local, "run_part", run_part)
    code, err, _ = run_cli(capsys, "build", recipe, "--workers", "2")
    assert code == 0, err
    uninterrupted = build(load_recipe(recipe), out=tmp_path / "one", workers=1, progress=False)
    assert _files(tmp_path / "out") == _files(tmp_path / "one")
    assert json.loads((tmp_path / "out" / "meta" / "manifest.json").read_text())["content_hash"] \
        == uninterrupted.content_hash


def test_two_workers_share_a_one_shard_build_and_write_the_same_bytes_as_one(tmp_path, monkeypatch):
    from dataforge.executors import local

    parts_file = tmp_path / "parts.txt"

    def recording_run_part(variants, part, on_episode=None):   # runs in the forked workers
        with parts_file.open("a") as out:
            out.write(" ".join(str(e.episode_id) for e in part.episodes) + "\n")
        return run_part(variants, part, on_episode)

    run_part = local.run_part
    monkeypatch.setattr(local, "run_part", recording_run_part)
    recipe = load_recipe(small_recipe(tmp_path, {"inputs.synthetic.episodes": 5, "output.shard_bytes": "1GB",
                                                 "camera.width": 32, "camera.height": 32,
                                                 "panorama.face_size": 32}))
    one = build(recipe, out=tmp_path / "one", workers=1, progress=False)
    assert not parts_file.exists()
    two = build(recipe, out=tmp_path / "two", workers=2, progress=False)
    assert one.shards == two.shards == 1
    # two workers, two parts each, of consecutive episodes in the shard's order
    assert sorted(parts_file.read_text().splitlines()) == ["1", "2", "3 4", "5"]
    assert two.content_hash == one.content_hash
    assert _files(tmp_path / "two") == _files(tmp_path / "one")
