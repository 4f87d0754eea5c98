"""Primitive granularity: the frame after every primitive action, as the history video, as rows, and as
table frames (the contract the exports read)."""
import io

import numpy as np
import pyarrow.parquet as pq
import pytest
from PIL import Image

from dataforge.actions import FORWARD, LEFT, RIGHT, STOP, future_labels, merge
from dataforge.builder import build
from dataforge.description import DatasetDescription
from dataforge.geometry import Pose
from dataforge.history import history_indices
from dataforge.inputs import readable_episodes, resolve_inputs
from dataforge.recipe import ActionsConfig, load_recipe
from dataforge.steps import plan_from, step_samples
from dataforge.trajectories.episode import Episode
from dataforge.trajectories.replay import replay
from dataforge.validate import validate
from tests.build_helpers import DEMO_RECIPE, demo_cache  # noqa: F401 - autouse fixture

F, L, R = FORWARD, LEFT, RIGHT
# 7 forwards (merged 3, 3, 1), 2 lefts, 1 right, stop: 11 primitives, 10 before the stop, 11 frames
ACTIONS = (F, F, F, F, F, F, F, L, L, R, STOP)
MERGED_STARTS = [0, 3, 6, 7, 9, 10]


def episode(actions=ACTIONS) -> Episode:
    return Episode(episode_id="e1", trajectory_id="t1", scene_id="demo", instruction="walk ahead, turn left",
                   start=Pose(np.zeros(3), 0.0), goals=(), reference_path=(), actions=tuple(actions),
                   forward_step_m=0.25, turn_step_deg=15.0, split="demo")


def test_merged_rows_are_the_merged_steps_frames():
    samples = step_samples(episode(), history_frames=8)
    assert [s.frame for s in samples] == MERGED_STARTS
    assert [s.step for s in samples] == list(range(6))
    assert all(s.at_merged_step for s in samples)
    assert [s.next_frame for s in samples] == MERGED_STARTS[1:] + [10]  # the stop's is its own
    assert samples[3].history == (0, 1, 2)


def test_primitive_history_spreads_over_every_frame_before_the_pose():
    samples = step_samples(episode(), history_frames=4, history_source="primitive")
    # merged step 3 (the first left) is seen at frame 7: frames 0..6 before it, linspace(0, 6, 4) = 0, 2, 4, 6
    assert samples[3].frame == 7 and samples[3].history == (0, 2, 4, 6)
    assert samples[5].history == (0, 3, 6, 9)  # the stop at frame 10: linspace(0, 9, 4) = 0, 3, 6, 9
    assert samples[0].history == ()


def test_primitive_rows_one_per_frame_labelled_with_the_merged_plan_from_there():
    samples = step_samples(episode(), future_actions=3, history_frames=8, rows="primitive")
    assert [s.frame for s in samples] == list(range(11))
    assert [s.step for s in samples] == [0, 0, 0, 1, 1, 1, 2, 3, 3, 4, 5]
    assert [s.at_merged_step for s in samples] == [f in MERGED_STARTS for f in range(11)]
    # frame 1: six forwards left, merged 3, 3, then the two lefts
    assert [label.text for label in samples[1].labels] == ["move forward 75 cm", "move forward 75 cm",
                                                           "turn left 30 degrees"]
    assert samples[1].next_frame == 4
    # frame 8: one left left, then the right, then stop
    assert [label.text for label in samples[8].labels] == ["turn left 15 degrees", "turn right 15 degrees", "stop"]
    # merged-step history: at frame 8 the merged steps 0..3 started before it
    assert samples[8].history == (0, 1, 2, 3)
    poses = replay(episode())
    for s in samples:
        np.testing.assert_allclose(s.pose.position, poses[s.frame].position)
        assert s.pose.yaw == poses[s.frame].yaw
        assert s.labels == tuple(future_labels(plan_from(ACTIONS, s.frame, ActionsConfig()), 0, 3))
        assert s.action.start == s.frame


def test_at_a_merged_step_the_plan_from_its_pose_is_the_episodes_own():
    merged = merge(ACTIONS)
    for t, action in enumerate(merged):
        assert plan_from(ACTIONS, action.start, ActionsConfig()) == merged[t:]


def test_unknown_granularity_is_refused():
    with pytest.raises(ValueError, match="unknown rows 'every'"):
        step_samples(episode(), rows="every")


SMALL = {"inputs.limit": 2, "camera.width": 32, "camera.height": 32, "panorama.face_size": 32,
         "history.frames": 4, "tasks": ["action", "pano_rgb", "instruction_reasoning"]}


def small_build(tmp_path, name, **overrides):
    recipe = load_recipe(DEMO_RECIPE).with_overrides(out=tmp_path / name, overrides={**SMALL, **overrides})
    build(recipe, progress=False)
    return recipe, tmp_path / name


def frames_of(out):
    return pq.read_table(sorted((out / "data" / "frames").glob("*.parquet"))).to_pylist()


@pytest.fixture(scope="module")
def primitive_build(tmp_path_factory, eco_cache):
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("DATAFORGE_CACHE", str(eco_cache))
        return small_build(tmp_path_factory.mktemp("primitive"), "out", **{"history.source": "primitive"})


def test_frames_table_has_one_row_per_frame_with_the_replayed_pose(primitive_build):
    recipe, out = primitive_build
    assert validate(out, progress=False) == []
    frames = frames_of(out)
    by_episode = {}
    for row in frames:
        by_episode.setdefault(row["episode_id"], []).append(row)
    assert len(by_episode) == 2
    steps = pq.read_table(sorted((out / "data" / "steps").glob("*.parquet"))).to_pylist()
    for episode_id, rows in by_episode.items():
        ep_steps = [s for s in steps if s["episode_id"] == episode_id]
        assert [r["frame_index"] for r in rows] == list(range(len(rows)))
        assert rows[0]["action"] == -1 and all(r["action"] in (1, 2, 3) for r in rows[1:])
        assert rows[0]["sample_id"] == f"demo/{episode_id}/f0"
        # frames = primitives before the stop + 1, and the merged steps' poses are among them
        count = sum(r["action"] != -1 for r in rows) + 1
        assert len(rows) == count
        for s in ep_steps:
            frame = next(r for r in rows if r["position"] == s["position"] and r["rotation"] == s["rotation"]
                         and r["step"] == s["step"])
            assert frame["rgb"]["bytes"] == s["rgb"]["bytes"]
        assert rows[-1]["step"] == ep_steps[-1]["step"]  # the stop step's frame is the last


def test_frames_table_poses_equal_replay_of_the_episode(primitive_build):
    recipe, out = primitive_build
    episodes = {str(e.episode_id): e for e in readable_episodes(recipe, resolve_inputs(recipe), [])}
    frames = frames_of(out)
    for episode_id in {r["episode_id"] for r in frames}:
        rows = [r for r in frames if r["episode_id"] == episode_id]
        ep = episodes[episode_id]
        poses = replay(ep)
        assert len(rows) == len(ep.actions) == len(poses)
        assert [r["action"] for r in rows] == [-1, *ep.actions[:-1]]
        np.testing.assert_allclose([r["position"] for r in rows], [p.position for p in poses])
        np.testing.assert_allclose([r["rotation"] for r in rows], [p.quaternion for p in poses])
        assert Image.open(io.BytesIO(rows[3]["rgb"]["bytes"])).size == (32, 32)


def test_primitive_history_shows_the_frames_it_names(primitive_build):
    recipe, out = primitive_build
    frames = {r["sample_id"]: r for r in frames_of(out)}
    steps = pq.read_table(sorted((out / "data" / "steps").glob("*.parquet"))).to_pylist()
    assert "history_steps" not in steps[0] and "frame_index" not in steps[0]
    row = steps[5]
    assert row["history_frames"]
    expected = [frames[f"demo/{row['episode_id']}/f{i}"]["rgb"]["bytes"] for i in row["history_frames"]]
    assert [h["bytes"] for h in row["history"]] == expected
    frame_of_row = next(r["frame_index"] for r in frames.values() if r["episode_id"] == row["episode_id"]
                        and r["position"] == row["position"] and r["rotation"] == row["rotation"]
                        and r["step"] == row["step"])
    assert row["history_frames"] == history_indices(frame_of_row, 4).tolist()
    description = DatasetDescription.read(out)
    assert set(description.tables) == {"steps", "reasoning", "frames"}
    assert description.tables["frames"].path == "data/frames/*.parquet"
    assert description.recipe["history"]["source"] == "primitive"
    assert "spread uniformly over all the frames" in description.tables["steps"].features["history_frames"].description


def test_primitive_rows_at_every_frame(tmp_path):
    recipe, out = small_build(tmp_path, "rows", **{"step_rows": "primitive", "inputs.limit": 1})
    assert validate(out, progress=False) == []
    steps = pq.read_table(sorted((out / "data" / "steps").glob("*.parquet"))).to_pylist()
    frames = frames_of(out)
    assert [s["frame_index"] for s in steps] == [f["frame_index"] for f in frames]
    assert [s["sample_id"] for s in steps] == [f["sample_id"] for f in frames]
    assert [s["rgb"]["bytes"] for s in steps] == [f["rgb"]["bytes"] for f in frames]
    from dataforge.preview import default_sample_id
    assert default_sample_id(out) == steps[len(steps) // 2]["sample_id"]
    merged = [s for s in steps if s["at_merged_step"]]
    assert [s["step"] for s in merged] == list(range(steps[0]["num_steps"]))
    assert all(len(s["pano_rgb"]) == 4 for s in steps)


def test_frames_table_alone_renders_the_in_between_frames_without_a_panorama(tmp_path):
    recipe, out = small_build(tmp_path, "table", **{"output.frames_table": True, "inputs.limit": 1})
    assert recipe.renders_frames and recipe.history.source == "merged" and recipe.step_rows == "merged"
    assert validate(out, progress=False) == []
    steps = pq.read_table(sorted((out / "data" / "steps").glob("*.parquet"))).to_pylist()
    frames = frames_of(out)
    assert len(frames) > len(steps) and "history_steps" in steps[0]
    by_pose = {(tuple(f["position"]), tuple(f["rotation"]), f["step"]): f for f in frames}
    for s in steps:
        assert by_pose[(tuple(s["position"]), tuple(s["rotation"]), s["step"])]["rgb"] == s["rgb"]


def test_a_referenced_primitive_history_needs_table_frames(tmp_path):
    from dataforge.recipe import RecipeError
    with pytest.raises(RecipeError, match="output.frames_table: history.storage reference with history.source "
                                          "primitive"):
        load_recipe(DEMO_RECIPE, {"history.source": "primitive", "history.storage": "reference",
                                  "output.frames_table": False})


def test_referenced_primitive_history_reads_back_from_table_frames(tmp_path):
    import dataforge
    _, embedded = small_build(tmp_path, "embed", **{"history.source": "primitive", "inputs.limit": 1})
    _, referenced = small_build(tmp_path, "ref", **{"history.source": "primitive", "inputs.limit": 1,
                                                    "history.storage": "reference"})
    rows = pq.read_table(sorted((referenced / "data" / "steps").glob("*.parquet"))).to_pylist()
    assert rows[4]["history"] == [] and rows[4]["history_frames"]
    assert dataforge.open(referenced)[4]["history"] == dataforge.open(embedded)[4]["history"]
    from dataforge.preview import default_sample_id, step_row
    sample_id = default_sample_id(referenced)
    assert [h["bytes"] for h in step_row(referenced, sample_id)["history"]] == \
        [h["bytes"] for h in step_row(embedded, sample_id)["history"]]


def test_referenced_merged_history_with_rows_at_every_frame_is_refused():
    from dataforge.recipe import RecipeError
    with pytest.raises(RecipeError, match="history.source: history.storage reference refers to merged steps"):
        load_recipe(DEMO_RECIPE, {"step_rows": "primitive", "history.storage": "reference"})


def test_preview_draws_a_history_of_frames(primitive_build):
    from dataforge.preview import contact_sheet, default_sample_id, step_row
    _, out = primitive_build
    row = step_row(out, default_sample_id(out))
    sheet, boxes = contact_sheet(row, DatasetDescription.read(out))
    assert sheet.ndim == 3 and [f"history[{i}]" for i in range(len(row["history"]))] == \
        [name for name in boxes if name.startswith("history")]


@pytest.mark.slow
def test_recovery_rollouts_have_frames_and_rows_at_every_frame(tmp_path):
    recipe, out = small_build(tmp_path, "recovery", **{"step_rows": "primitive", "inputs.limit": 1,
                                                       "recovery.enabled": True, "recovery.rollouts": 1,
                                                       "recovery.beta": 0.5})
    assert validate(out, progress=False) == []
    frames = frames_of(out)
    steps = pq.read_table(sorted((out / "data" / "steps").glob("*.parquet"))).to_pylist()
    rollouts = sorted({r["episode_id"] for r in frames if "-r" in r["episode_id"]})
    assert rollouts, "a rollout was kept"
    for episode_id in rollouts:
        mine = [s for s in steps if s["episode_id"] == episode_id]
        assert [s["frame_index"] for s in mine] == [f["frame_index"] for f in frames if f["episode_id"] == episode_id]
        assert all(s["source"] == "recovery" for s in mine)


def test_primitive_reasoning_frames_spread_over_every_frame(primitive_build):
    recipe, out = primitive_build
    frames = {r["sample_id"]: r for r in frames_of(out)}
    reasoning = pq.read_table(sorted((out / "data" / "reasoning").glob("*.parquet"))).to_pylist()
    for row in reasoning:
        count = sum(r["episode_id"] == row["episode_id"] for r in frames.values())
        assert row["frame_indices"] == history_indices(count, 4).tolist()  # over frames 0 .. count-1
        assert [f["bytes"] for f in row["frames"]] == \
            [frames[f"{row['sample_id']}/f{i}"]["rgb"]["bytes"] for i in row["frame_indices"]]
