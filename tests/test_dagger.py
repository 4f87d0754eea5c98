"""Closed-loop rollouts (dataforge.dagger): the metrics as VLN-CE defines them, the built-in policies, the loop's
rollouts through the build (every table, resume, determinism) and a broken policy's one-line error."""
import json
import math
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from dataforge.builder import build
from dataforge.dagger import beta, closed_loop_metrics, dtw_m, ndtw, path_length_m
from dataforge.recipe import load_recipe
from dataforge.validate import validate
from build_helpers import demo_cache, run_cli, small_recipe  # noqa: F401 - demo_cache is an autouse fixture
import dagger_helpers

TESTS = Path(__file__).resolve().parent
# 32 px, no panorama, the action task alone: a closed-loop build of three demo episodes in a few seconds
TINY = {"camera.width": 32, "camera.height": 32, "panorama.enabled": False, "tasks": ["action"],
        "history.frames": 2, "inputs.synthetic.episodes": 3, "output.shard_bytes": "100kB",
        "workers": 1}  # one process: the helper policies record their calls in this one


def tiny(folder: Path, **dagger) -> Path:
    return small_recipe(folder, {**TINY, **{f"dagger.{k}": v for k, v in dagger.items()}})


def planned(recipe_path: Path) -> tuple:
    """The recipe, and its episodes with their loaded scene: (recipe, [(episode, scene)])."""
    from dataforge.planning import plan_build
    from dataforge.scenes import get_scene

    recipe = load_recipe(recipe_path)
    with plan_build(recipe) as plan:
        return recipe, [(episode, get_scene(shard.scene_path, recipe.inputs.up_axis))
                        for shard in plan.shards for episode in shard.episodes]


@pytest.fixture(scope="module")
def demo_episode(tmp_path_factory, eco_cache):
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("DATAFORGE_CACHE", str(eco_cache))
        return planned(tiny(tmp_path_factory.mktemp("episode")))[1][0][0]


def rollout_rows(out: Path) -> list[dict]:
    return [row for f in sorted((out / "data" / "rollouts").glob("*.parquet")) for row in pq.read_table(f).to_pylist()]


# ---------------------------------------------------------------- metrics on hand-made paths

def test_path_length_sums_the_straight_segments():
    assert path_length_m([[0, 0, 0], [3, 0, 0], [3, 0, 4]]) == pytest.approx(7.0)


def test_dtw_of_a_path_against_a_shorter_reference_aligns_the_middle_point_to_its_nearest():
    path = [[0, 0, 0], [1, 0, 0], [2, 0, 0]]
    reference = [[0, 0, 0], [2, 0, 0]]
    # (0,0) 0 + (1,0) or (1,1) 1 + (2,1) 0: the least monotone alignment costs 1 metre
    assert dtw_m(path, reference) == pytest.approx(1.0)
    assert ndtw(path, reference) == pytest.approx(math.exp(-1.0 / (2 * 3.0)))


def test_ndtw_drops_repeated_positions_and_is_one_on_the_reference_itself():
    reference = [[0, 0, 0], [0, 0, -1], [0, 0, -2]]
    stuttering = [[0, 0, 0], [0, 0, 0], [0, 0, -1], [0, 0, -1], [0, 0, -2]]
    assert ndtw(stuttering, reference) == 1.0


def test_dtw_of_an_offset_path_is_the_sum_of_its_offsets():
    reference = np.array([[0, 0, 0], [0, 0, -1], [0, 0, -2], [0, 0, -3]], float)
    offset = reference + [0.5, 0, 0]
    assert dtw_m(offset, reference) == pytest.approx(4 * 0.5)


def test_metrics_of_a_stop_short_of_the_goal_follow_vln_ce():
    # walked 4 m along x toward a goal 6 m away (geodesic = straight), stopped 2 m from it
    positions = [[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0], [4, 0, 0], [4, 0, 0]]
    reference = [[0, 0, 0], [2, 0, 0], [4, 0, 0], [6, 0, 0]]
    metrics = closed_loop_metrics(positions, start_distance_m=6.0, final_distance_m=2.0, nearest_distance_m=2.0,
                                  reference=reference, stopped=True)
    dtw = 0 + 1 + 0 + 1 + 0 + 2  # (0,0) (1,0|1) (2,1) (3,1|2) (4,2) then the reference's (6, 0) against (4, 0)
    assert metrics["distance_to_goal"] == 2.0 and metrics["success"] == 1 and metrics["oracle_success"] == 1
    assert metrics["path_length"] == pytest.approx(4.0)
    assert metrics["spl"] == pytest.approx(1 * 6.0 / max(6.0, 4.0))
    assert metrics["ndtw"] == pytest.approx(math.exp(-dtw / (4 * 3.0)))
    assert metrics["sdtw"] == pytest.approx(metrics["ndtw"])
    assert metrics["steps"] == 5


def test_no_success_without_stop_or_beyond_three_metres_but_oracle_success_counts_the_nearest():
    positions = [[0, 0, 0], [0, 0, -2], [0, 0, -4]]
    reference = [[0, 0, 0], [0, 0, -5]]
    ran_out = closed_loop_metrics(positions, 5.0, 1.0, 1.0, reference, stopped=False)
    assert ran_out["success"] == 0 and ran_out["spl"] == 0 and ran_out["sdtw"] == 0 and ran_out["oracle_success"] == 1
    overshot = closed_loop_metrics(positions, 5.0, 3.0, 2.5, reference, stopped=True)
    assert overshot["success"] == 0 and overshot["oracle_success"] == 1  # strictly less than 3 m, as VLN-CE
    detour = closed_loop_metrics(positions, 2.0, 0.5, 0.5, reference, stopped=True)
    assert detour["spl"] == pytest.approx(2.0 / 4.0)


def test_rxr_ce_rollouts_move_without_sliding_as_vln_ce_s_rxr_task():
    recipes = TESTS.parent / "recipes"
    rxr, r2r = load_recipe(recipes / "rxr_ce.yaml").dagger.agent, load_recipe(recipes / "r2r_ce.yaml").dagger.agent
    assert (rxr.radius_m, rxr.height_m, rxr.slide) == (0.18, 0.88, False)
    assert (r2r.radius_m, r2r.height_m, r2r.slide) == (0.1, 1.5, True)


def test_beta_is_p_to_the_round_and_zero_for_p_zero():
    assert beta(0.9, 0) == 1.0 and beta(0.9, 2) == pytest.approx(0.81) and beta(0.0, 0) == 0.0


# ---------------------------------------------------------------- the built-in policies

def observation(episode_id="7", expert_action=1):
    from dataforge.geometry import Pose
    from dataforge.policies import Observation
    return Observation(episode_id, 0, Pose(np.zeros(3), 0.0), "go", (), expert_action)


def test_the_random_policy_repeats_an_episode_s_actions_after_a_reset(demo_episode):
    from dataforge.policies import policy_factory
    episode = demo_episode
    runs = []
    for _ in range(2):
        policy = policy_factory("random")(0, "cpu", seed=3)
        policy.reset(episode)
        runs.append([policy.act([observation(str(episode.episode_id))])[0] for _ in range(20)])
    assert runs[0] == runs[1] and set(runs[0]) <= {0, 1, 2, 3} and len(set(runs[0])) > 1


def test_the_perturbed_policy_is_the_expert_at_beta_zero_and_deviates_at_beta_one(demo_episode):
    from dataforge.policies import policy_factory
    episode = demo_episode
    calm, wild = (policy_factory("perturbed")(0, "cpu", beta=b) for b in (0.0, 1.0))
    for policy in (calm, wild):
        policy.reset(episode)
    assert [calm.act([observation(str(episode.episode_id), a)])[0] for a in (1, 2, 3, 1)] == [1, 2, 3, 1]
    # a wrong turn turns against the expert's turn; a skipped turn goes forward instead
    assert all(wild.act([observation(str(episode.episode_id), 2)])[0] in (1, 3) for _ in range(5))


def test_an_unknown_policy_name_is_one_line_naming_dagger_policy(tmp_path, capsys):
    code, err, _ = run_cli(capsys, "-q", "rollout", tiny(tmp_path), "--policy", "no_such_policy")
    assert code == 2 and len(err) == 1
    assert "dagger.policy" in err[0] and "no_such_policy" in err[0] and "expert" in err[0]
    assert not (tmp_path / "out").exists()


def test_a_factory_that_cannot_start_is_one_line_naming_its_settings(tmp_path, capsys):
    recipe = tiny(tmp_path, policy="replay", policy_settings={"path": str(tmp_path / "missing.jsonl")})
    code, err, _ = run_cli(capsys, "-q", "rollout", recipe)
    assert code == 2 and len(err) == 1, err
    assert "dagger.policy: policy 'replay' did not start with dagger.policy_settings" in err[0]
    assert "FileNotFoundError" in err[0] and "missing.jsonl" in err[0]
    assert not (tmp_path / "out" / "meta" / "manifest.json").exists()


def test_recovery_and_dagger_rollouts_are_built_apart(tmp_path, capsys):
    recipe = small_recipe(tmp_path, {**TINY, "recovery.enabled": True})
    code, err, _ = run_cli(capsys, "-q", "rollout", recipe, "--policy", "expert")
    assert code == 2 and len(err) == 1 and "dagger.policy: one build makes one kind of rollout" in err[0]


def test_a_rollout_without_a_policy_says_how_to_name_one(tmp_path, capsys):
    code, err, _ = run_cli(capsys, "-q", "rollout", tiny(tmp_path))
    assert code == 2 and len(err) == 1 and "dagger.policy" in err[0] and "--policy" in err[0]


# ---------------------------------------------------------------- the loop through a build

def test_the_expert_policy_reaches_every_demo_goal(tmp_path, capsys):
    recipe = small_recipe(tmp_path, {**TINY, "inputs.synthetic.episodes": 6, "dagger.policy": "expert",
                                     "dagger.p": 0.0})
    code, err, out = run_cli(capsys, "-q", "build", recipe)
    assert code == 0, err
    rows = rollout_rows(tmp_path / "out")
    assert len(rows) == 6
    for row in rows:
        assert row["success"] == 1 and row["spl"] >= 0.95 and row["stopped"], row["episode_id"]
        assert row["policy_steps"] == row["steps"] and row["expert_steps"] == 0 and row["interventions"] == 0
    assert "closed loop: 6 rollouts (6 kept): success 1.000" in out


def test_a_policy_that_stops_at_once_fails_at_the_geodesic_start_goal_distance(tmp_path, capsys):
    from dataforge.recovery.navigation import NavGrid

    recipe = tiny(tmp_path, policy="dagger_helpers:stop_at_once", p=0.0, stop_far_m=None)
    code, err, _ = run_cli(capsys, "-q", "rollout", recipe)
    assert code == 0, err
    loaded, episodes = planned(recipe)
    rows = {row["source_episode_id"]: row for row in rollout_rows(tmp_path / "out")}
    assert len(rows) == 3
    for episode, scene in episodes:
        row = rows[str(episode.episode_id)]
        geodesic = NavGrid.for_scene(scene, loaded.dagger.agent).geodesic_distance(episode.start.position,
                                                                                  episode.goal)
        assert row["success"] == 0 and row["spl"] == 0 and row["steps"] == 1 and row["path_length"] == 0
        assert row["distance_to_goal"] == pytest.approx(geodesic) and geodesic > 3.0


@pytest.fixture(scope="module")
def mixed(tmp_path_factory, eco_cache):
    """A build of the perturbed policy at beta 0.5 (round 1) with the episodes' own rows and table frames."""
    folder = tmp_path_factory.mktemp("mixed")
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("DATAFORGE_CACHE", str(eco_cache))
        recipe = small_recipe(folder, {**TINY, "output.frames_table": True, "dagger.policy": "perturbed",
                                       "dagger.round": 1, "dagger.p": 0.5, "dagger.keep_oracle": True})
        build(recipe, progress=False)
    return folder / "out"


def test_rollouts_go_through_every_table_and_validate(mixed, tmp_path, capsys):
    out = mixed
    steps = pq.read_table(out / "data" / "steps").to_pylist()
    frames = pq.read_table(out / "data" / "frames").to_pylist()
    rollouts = rollout_rows(out)
    assert {r["episode_id"] for r in steps if r["source"] == "dagger"} == {r["episode_id"] for r in rollouts} \
        == {r["episode_id"] for r in frames if r["episode_id"].endswith("-d1")}
    assert {r["source"] for r in steps} == {"oracle", "dagger"}
    for row in rollouts:  # beta 0.5: both drove
        assert row["expert_steps"] and row["policy_steps"] and row["round"] == 1 and row["policy"] == "perturbed"
        assert len(row["path"]) == 3 * (row["steps"] + 1) and len(row["expert_acted"]) == row["steps"]
    info = json.loads((out / "meta" / "info.json").read_text())
    assert info["dagger"]["metrics"]["rollouts"] == 3 and "rollouts" in info["tables"]
    assert "## Closed-loop metrics" in (out / "README.md").read_text()
    code, err, report = run_cli(capsys, "inspect", out)
    assert code == 0 and "closed loop: 3 rollouts (3 kept): success " in report, err
    assert validate(out, progress=False) == []
    code, err, _ = run_cli(capsys, "-q", "export", out, "--to", "streamvln", tmp_path / "streamvln")
    assert code == 0, err
    videos = {a["video"]: a for a in json.loads((tmp_path / "streamvln" / "demo" / "annotations.json").read_text())}
    rollout = videos["images/house_0_demo_000001_d1"]  # beside the episode's own, house_0_demo_000001
    assert rollout["id"] == 1 and "images/house_0_demo_000001" in videos
    assert len(rollout["actions"]) == len(list((tmp_path / "streamvln" / "demo" / rollout["video"] / "rgb").iterdir()))


def test_the_policy_sees_the_batch_s_rgb_frames_in_one_call_and_its_queued_actions_are_taken(tmp_path, capsys):
    dagger_helpers.CALLS.clear()
    recipe = small_recipe(tmp_path, {**TINY, "output.shard_bytes": "10MB", **{f"dagger.{k}": v for k, v in dict(
        policy="dagger_helpers:recording", p=0.0, stop_far_m=None, intervene_after=None, max_steps=7,
        batch_size=3).items()}})
    code, err, out = run_cli(capsys, "-q", "rollout", recipe)
    assert code == 0, err
    # 7 steps of queued triples: asked at steps 0, 3 and 6, each time for the three episodes at once
    assert [len(call) for call in dagger_helpers.CALLS] == [3, 3, 3]
    assert all(shape == (32, 32, 3) and dtype == "uint8" for call in dagger_helpers.CALLS for _, shape, dtype in call)
    for row in rollout_rows(tmp_path / "out"):
        assert row["steps"] == 7 and not row["stopped"] and row["success"] == 0
    assert "9 observations in 3 policy calls" in out


def test_a_policy_may_observe_depth_in_metres_and_every_earlier_frame(tmp_path, capsys):
    dagger_helpers.CALLS.clear()
    recipe = tiny(tmp_path, policy="dagger_helpers:seeing", p=0.0, stop_far_m=None, intervene_after=None,
                  max_steps=3)
    code, err, _ = run_cli(capsys, "-q", "rollout", recipe, "--limit", "1")
    assert code == 0, err
    calls = [entry for call in dagger_helpers.CALLS for entry in call]
    assert [(step, frames) for _, step, frames, *_ in calls] == [(0, 0), (1, 1), (2, 2)]
    for _, _, _, shape, dtype, deepest, instruction, rgb_shape in calls:
        assert shape == (32, 32) and dtype == "float32" and 0.5 < deepest < 20.0  # metres inside the house
        assert rgb_shape == (32, 32, 3) and instruction


def test_replayed_actions_labelled_as_executed_are_the_rows_actions(tmp_path, capsys):
    actions = tmp_path / "actions.jsonl"
    actions.write_text("".join(json.dumps({"episode_id": str(i), "actions": [1, 1, 2, 2, 1, 0]}) + "\n"
                               for i in (1, 2, 3)))
    recipe = small_recipe(tmp_path, {**TINY, "future_actions": 1, "actions.max_merge": 1, "dagger.policy": "replay",
                                     "dagger.policy_settings": {"path": str(actions)}, "dagger.p": 0.0,
                                     "dagger.stop_far_m": None, "dagger.labels": "executed"})
    code, err, _ = run_cli(capsys, "-q", "build", recipe)
    assert code == 0, err
    steps = pq.read_table(tmp_path / "out" / "data" / "steps").to_pylist()
    for episode_id in ("1-d0", "2-d0", "3-d0"):
        texts = [row["actions_text"] for row in steps if row["episode_id"] == episode_id]
        assert texts == ["move forward 25 cm", "move forward 25 cm", "turn left 15 degrees", "turn left 15 degrees",
                         "move forward 25 cm", "stop"]
    assert all(row["steps"] == 6 and row["stopped"] for row in rollout_rows(tmp_path / "out"))


def test_with_expert_labels_the_first_row_says_what_the_expert_does_at_the_start(tmp_path, capsys):
    from dataforge.actions import KINDS
    from dataforge.recovery import Collider, Oracle

    actions = tmp_path / "actions.jsonl"
    actions.write_text("".join(json.dumps({"episode_id": str(i), "actions": [3, 3, 3, 0]}) + "\n" for i in (1, 2, 3)))
    recipe = small_recipe(tmp_path, {**TINY, "future_actions": 1, "actions.max_merge": 1, "dagger.policy": "replay",
                                     "dagger.policy_settings": {"path": str(actions)}, "dagger.p": 0.0,
                                     "dagger.stop_far_m": None, "dagger.labels": "expert"})
    code, err, _ = run_cli(capsys, "-q", "rollout", recipe)
    assert code == 0, err
    loaded, episodes = planned(recipe)
    steps = pq.read_table(tmp_path / "out" / "data" / "steps").to_pylist()
    firsts = []
    for episode, scene in episodes:
        expert = Oracle(episode, Collider(scene, loaded.dagger.agent), loaded.dagger.stop_radius_m)
        first = next(row for row in steps if row["episode_id"] == f"{episode.episode_id}-d0" and row["step"] == 0)
        firsts.append(first["actions"][0]["kind"])
        assert firsts[-1] == KINDS[expert.act(episode.start, 0)[0]]
    assert set(firsts) != {"right"}  # not the replayed (executed) action


def test_the_factory_is_called_once_per_worker_process_with_its_index_and_the_device(tmp_path, capsys,
                                                                                     monkeypatch):
    log = tmp_path / "factory.log"
    monkeypatch.setenv("DAGGER_FACTORY_LOG", str(log))
    recipe = tiny(tmp_path, policy="dagger_helpers:logged", p=0.0, stop_far_m=None, device="cuda:7")
    code, err, _ = run_cli(capsys, "-q", "rollout", recipe, "--workers", "2")
    assert code == 0, err
    calls = log.read_text().splitlines()  # three shards on two workers: one call per worker that ran one
    assert 1 <= len(calls) == len(set(calls)) and set(calls) <= {"0 cuda:7", "1 cuda:7"}
    assert len(rollout_rows(tmp_path / "out")) == 3


def test_keep_filters_drop_the_rows_of_failed_rollouts_but_not_their_metrics(tmp_path, capsys):
    recipe = tiny(tmp_path, policy="dagger_helpers:stop_at_once", p=0.0, stop_far_m=None, keep_within_m=0.5,
                  keep_oracle=True)
    code, err, out = run_cli(capsys, "-q", "rollout", recipe)
    assert code == 0, err
    rows = rollout_rows(tmp_path / "out")
    assert len(rows) == 3 and not any(row["kept"] for row in rows)
    steps = pq.read_table(tmp_path / "out" / "data" / "steps").to_pylist()
    assert {row["source"] for row in steps} == {"oracle"}  # the episodes' own rows alone
    assert "closed loop: 3 rollouts (0 kept): success 0.000" in out
    only_rollouts = tmp_path / "ratio"
    only_rollouts.mkdir()
    code, err, _ = run_cli(capsys, "-q", "rollout", tiny(only_rollouts, policy="expert", p=0.0, max_path_ratio=0.5))
    assert code == 0, err  # no path is half the reference's: a dataset of metrics alone, no step rows
    assert not any(row["kept"] for row in rollout_rows(only_rollouts / "out"))
    assert json.loads((only_rollouts / "out" / "meta" / "info.json").read_text())["counts"]["steps"] == 0
    assert validate(only_rollouts / "out", progress=False) == []


def test_a_stop_far_from_the_goal_hands_over_to_the_expert_until_a_stop_counts(tmp_path, capsys):
    recipe = tiny(tmp_path, policy="dagger_helpers:stop_at_once", p=0.0, stop_far_m=3.0, takeover_steps=5)
    code, err, _ = run_cli(capsys, "-q", "rollout", recipe)
    assert code == 0, err
    for row in rollout_rows(tmp_path / "out"):
        # every decision of the policy is a STOP: refused (the expert drives 5 steps) until one is within 3 m
        assert row["interventions"] >= 1 and row["success"] == 1 and row["distance_to_goal"] < 3.0
        assert row["policy_steps"] == 1 and not row["expert_acted"][-1] and row["stopped"]
        takeovers = row["intervention_steps"]
        assert takeovers == list(range(0, 5 * len(takeovers), 5))
        assert all(row["expert_acted"][:-1])


def test_a_run_of_disagreements_hands_over_to_the_expert(tmp_path, capsys):
    recipe = tiny(tmp_path, policy="dagger_helpers:spinning", p=0.0, intervene_after=3, takeover_steps=4,
                  stop_far_m=None, max_steps=60)
    code, err, _ = run_cli(capsys, "-q", "rollout", recipe)
    assert code == 0, err
    for row in rollout_rows(tmp_path / "out"):
        acted = row["expert_acted"]
        assert row["interventions"] >= 2
        for step in row["intervention_steps"]:  # three policy turns (the last one replaced), then the expert
            assert acted[step - 2:step] == [False, False] and all(acted[step:step + 4])


@pytest.mark.parametrize("policy, says", [
    ("dagger_helpers:raising", "act() raised RuntimeError: the model ran out of memory"),
    ("dagger_helpers:hanging", "act() gave no answer within 0.5 s (dagger.policy_timeout_s)"),
    ("dagger_helpers:unknown_action", "act() returned an unknown action 7"),
])
def test_a_broken_policy_is_one_line_naming_it_and_the_episode_and_nothing_is_done(tmp_path, capsys, policy, says):
    recipe = tiny(tmp_path, policy=policy, p=0.0, batch_size=1, policy_timeout_s=0.5)
    dagger_helpers.RELEASE.clear()
    try:
        code, err, _ = run_cli(capsys, "-q", "rollout", recipe, "--limit", "2")
    finally:
        dagger_helpers.RELEASE.set()
    assert code == 2 and len(err) == 1, err
    assert f"policy '{policy}' on episode 1: {says}" in err[0] and "dagger.policy" in err[0]
    assert not (tmp_path / "out" / "meta" / "manifest.json").exists()
    assert not list((tmp_path / "out").glob("meta/shards/*.json"))


@pytest.mark.slow
def test_a_deterministic_policy_gives_the_same_bytes_on_a_rerun_and_after_a_sigkill(tmp_path):
    recipe = tiny(tmp_path, policy="perturbed", round=1, p=0.5)
    first = build(recipe, out=tmp_path / "first", progress=False)
    again = build(recipe, out=tmp_path / "again", progress=False)
    assert again.content_hash == first.content_hash and first.shards == 3
    out = tmp_path / "killed"
    with (tmp_path / "stderr.txt").open("w") as stderr:
        process = subprocess.Popen([sys.executable, "-m", "dataforge.cli", "-q", "rollout", str(recipe), "--out",
                                    str(out)], stdout=subprocess.DEVNULL, stderr=stderr)
    deadline = time.monotonic() + 120
    while not (out / "meta" / "shards" / "shard-00000.json").exists():
        assert process.poll() is None, (tmp_path / "stderr.txt").read_text()
        assert time.monotonic() < deadline
        time.sleep(0.005)
    process.send_signal(signal.SIGKILL)
    assert process.wait() == -signal.SIGKILL
    assert not (out / "meta" / "manifest.json").exists()
    resumed = build(recipe, out=out, progress=False)
    assert resumed.shards_skipped_done >= 1 and resumed.content_hash == first.content_hash
    assert rollout_rows(out) == rollout_rows(tmp_path / "first")


def test_two_workers_sharing_one_shard_roll_out_the_same_bytes_as_one(tmp_path):
    recipe = small_recipe(tmp_path, {**TINY, "output.shard_bytes": "10MB", "inputs.synthetic.episodes": 4,
                                     "dagger.policy": "perturbed", "dagger.round": 1, "dagger.p": 0.5})
    one = build(recipe, out=tmp_path / "one", workers=1, progress=False)
    two = build(recipe, out=tmp_path / "two", workers=2, progress=False)
    assert one.shards == two.shards == 1 and two.content_hash == one.content_hash
    assert rollout_rows(tmp_path / "two") == rollout_rows(tmp_path / "one")


def test_workers_sharing_one_shard_ask_the_policy_about_the_same_batches_as_one(tmp_path):
    # 7 episodes in batches of 3: parts cut mid-batch would make more, smaller policy calls
    recipe = small_recipe(tmp_path, {**TINY, "output.shard_bytes": "10MB", "inputs.synthetic.episodes": 7,
                                     "dagger.policy": "random", "dagger.round": 1, "dagger.p": 0.5, "dagger.batch_size": 3})
    one = build(recipe, out=tmp_path / "one", workers=1, progress=False)
    three = build(recipe, out=tmp_path / "three", workers=3, progress=False)
    assert one.shards == three.shards == 1 and three.content_hash == one.content_hash
    assert three.dagger["policy_calls"] == one.dagger["policy_calls"]
    for meta in ("manifest.json", "shards/shard-00000.json"):
        assert (tmp_path / "three" / "meta" / meta).read_bytes() == (tmp_path / "one" / "meta" / meta).read_bytes()


def test_a_shard_is_split_between_batches_of_the_closed_loop():
    from dataforge.planning import ShardPlan
    from dataforge.worker import split_plan

    plan = ShardPlan(0, "train", "s.glb", Path("s.glb"), list(range(10)), 0)
    assert [part.episodes for part in split_plan(plan, 4, batch_size=3)] == [[0, 1, 2], [3, 4, 5], [6, 7, 8], [9]]
    assert [part.episodes for part in split_plan(plan, 2, batch_size=3)] == [[0, 1, 2, 3, 4, 5], [6, 7, 8, 9]]
    assert [part.episodes for part in split_plan(plan, 9, batch_size=3)] == [[0, 1, 2], [3, 4, 5], [6, 7, 8], [9]]
    assert [len(part.episodes) for part in split_plan(plan, 4)] == [2, 3, 3, 2]


# ---------------------------------------------------------------- the top-down map

def map_of(out: Path, episode: str):
    from dataforge.description import DatasetDescription
    from dataforge.preview import episode_top_down, floor_cells, top_down_map

    view = episode_top_down(out, episode)
    image, frame = top_down_map(view, floor_cells(DatasetDescription.read(out), view))
    return view, image, frame


def colour_at(image, frame, point) -> tuple:
    x, y = frame.pixels(np.asarray(point)[None])[0]
    return tuple(int(v) for v in image[y, x])


def test_a_rollout_s_map_shows_the_floor_the_reference_who_drove_and_the_goal(mixed):
    from dataforge.preview import BACKGROUND, EXPERT, GOAL, POLICY, START, WALKABLE

    row = next(r for r in rollout_rows(mixed) if r["episode_id"] == "1-d1")
    view, image, frame = map_of(mixed, "demo/1-d1")
    path = np.reshape(row["path"], (-1, 3))
    np.testing.assert_array_equal(view.path, path)
    assert colour_at(image, frame, path[0]) == START and colour_at(image, frame, row["goal"]) == GOAL
    # the middle of each forward step is drawn in its driver's colour (but where a later step crosses it)
    drivers = [(EXPERT if by_expert else POLICY, colour_at(image, frame, (path[i] + path[i + 1]) / 2))
               for i, by_expert in enumerate(row["expert_acted"])
               if np.linalg.norm(path[i + 1] - path[i]) > 0.2
               and min(np.linalg.norm((path[i] + path[i + 1]) / 2 - p) for p in (path[0], row["goal"])) > 0.3]
    assert {driver for driver, _ in drivers} == {EXPERT, POLICY}
    assert sum(driver == drawn for driver, drawn in drivers) >= 0.8 * len(drivers)
    colours = {tuple(int(v) for v in pixel) for pixel in image.reshape(-1, 3)}
    assert WALKABLE in colours and BACKGROUND in colours  # floor, and walls or furniture beside it


def test_a_plain_episode_s_map_is_its_own_path(mixed, tmp_path, capsys):
    from dataforge.preview import REFERENCE, START

    view, image, frame = map_of(mixed, "demo/1")
    assert view.expert_acted is None and len(view.path) > 10
    assert colour_at(image, frame, view.path[0]) == START
    assert colour_at(image, frame, view.path[len(view.path) // 2]) == REFERENCE
    code, err, out = run_cli(capsys, "preview", mixed, "--map", "demo/1-d1", "-o", tmp_path / "map.png")
    assert code == 0 and (tmp_path / "map.png").stat().st_size > 0, err
    code, err, _ = run_cli(capsys, "preview", mixed, "--map", "demo/99")
    assert code == 2 and len(err) == 1 and "no episode 'demo/99'" in err[0]


# ---------------------------------------------------------------- what a user's policy sees and answers

def test_actions_may_be_numpy_or_torch_integers_but_not_floats_bools_or_text():
    from dataforge.policies import action_queue
    torch = pytest.importorskip("torch")
    assert action_queue(np.int64(2)) == [2] and action_queue(np.array([1, 1, 0])) == [1, 1, 0]
    assert action_queue(torch.tensor(3)) == [3] and action_queue(torch.tensor([1, 2])) == [1, 2]
    assert action_queue(torch.tensor([[1, 0], [2, 3]])[1]) == [2, 3]
    for wrong in (torch.tensor(1.0), torch.tensor(True), 1.0, True, "1", None, np.float32(1)):
        with pytest.raises(ValueError, match="unknown action"):
            action_queue(wrong)


def test_a_policy_answering_with_a_tensor_drives(tmp_path, capsys):
    pytest.importorskip("torch")
    recipe = tiny(tmp_path, policy="dagger_helpers:tensor_actions", p=0.0, stop_far_m=None)
    code, err, _ = run_cli(capsys, "-q", "rollout", recipe, "--limit", "1")
    assert code == 0, err
    assert [(row["steps"], row["policy_steps"]) for row in rollout_rows(tmp_path / "out")] == [(5, 5)]


def test_a_factory_that_makes_no_policy_is_one_line_naming_it(tmp_path, capsys):
    code, err, _ = run_cli(capsys, "-q", "rollout", tiny(tmp_path), "--policy", "dagger_helpers:without_act")
    assert code == 2 and len(err) == 1, err
    assert "dagger.policy: policy 'dagger_helpers:without_act' made a WithoutAct without act()" in err[0]
    assert not (tmp_path / "out").exists()


def test_a_replay_file_s_bad_line_is_named_by_its_number(tmp_path, capsys):
    actions = tmp_path / "actions.jsonl"
    actions.write_text(json.dumps({"episode_id": "1", "actions": [1, 0]}) + "\n\n{\"episode_id\": \"2\"}\n")
    recipe = tiny(tmp_path, policy="replay", policy_settings={"path": str(actions)})
    code, err, _ = run_cli(capsys, "-q", "rollout", recipe)
    assert code == 2 and len(err) == 1, err
    assert f"{actions} line 3: expected {{\"episode_id\": ..., \"actions\": [ids]}}" in err[0]


@pytest.mark.parametrize("episode_format", ["r2r_ce", "rxr_ce"])
def test_the_policy_sees_the_instruction_s_tokens_as_the_episode_file_gives_them(tmp_path, capsys, scene_demo,
                                                                                  episode_format):
    from build_helpers import demo_split, r2r_recipe, write_split

    scenes_root, episodes_dir = scene_demo
    episodes_dir, content, ground_truth = demo_split(episodes_dir, tmp_path)
    content["episodes"] = content["episodes"][:2]
    for i, record in enumerate(content["episodes"]):
        record["instruction"]["instruction_tokens"] = [7 + i, 8, 9]
    expected = {str(r["episode_id"]): (7 + i, 8, 9) for i, r in enumerate(content["episodes"])}
    write_split(episodes_dir, content, ground_truth)
    overrides = {**TINY, "dagger.policy": "dagger_helpers:tokens", "dagger.p": 0.0, "dagger.stop_far_m": None}
    if episode_format == "rxr_ce":  # the same episodes as RxR-CE's guide file, tokens as strings
        dagger_helpers.write_rxr_guide(episodes_dir, content, ground_truth)
        overrides.update({"inputs.format": "rxr_ce", "inputs.role": "guide", "actions.turn_step_deg": 15})
        expected = {k: tuple(str(t) for t in v) for k, v in expected.items()}
    dagger_helpers.CALLS.clear()
    code, err, _ = run_cli(capsys, "-q", "build", r2r_recipe(tmp_path, episodes_dir, scenes_root, overrides))
    assert code == 0, err  # extra_columns is empty: the rows do not carry the tokens, the policy sees them
    assert dict(entry for call in dagger_helpers.CALLS for entry in call) == expected


def test_preview_shows_a_kept_rollout_when_the_first_shard_s_was_dropped_and_says_when_none_was(tmp_path, capsys):
    recipe = tiny(tmp_path, policy="dagger_helpers:first_stops", p=0.0, stop_far_m=None, keep_within_m=1.0)
    code, err, _ = run_cli(capsys, "-q", "rollout", recipe)
    assert code == 0, err
    assert {row["episode_id"]: row["kept"] for row in rollout_rows(tmp_path / "out")} \
        == {"1-d0": False, "2-d0": True, "3-d0": True}
    code, err, out = run_cli(capsys, "preview", tmp_path / "out", "-o", tmp_path / "preview.png")
    assert code == 0 and out.startswith("demo/2-d0/"), err
    code, err, _ = run_cli(capsys, "-q", "rollout", recipe, "--out", tmp_path / "none", "--set",
                           "dagger.policy=dagger_helpers:stop_at_once")
    assert code == 0, err
    code, err, _ = run_cli(capsys, "preview", tmp_path / "none", "-o", tmp_path / "none.png")
    assert code == 2 and err == [f"dataforge: error: {tmp_path / 'none'}: sample: the dataset has no step rows"]


def test_a_policy_module_python_cannot_find_says_where_to_put_it(tmp_path, capsys):
    (tmp_path / "needs_a_dependency.py").write_text("import no_such_dependency\n")
    code, err, _ = run_cli(capsys, "-q", "rollout", tiny(tmp_path), "--policy", "my_nav.policy:make")
    assert code == 2 and len(err) == 1
    assert err[0].endswith("cannot load policy factory 'my_nav.policy:make': No module named 'my_nav' "
                           "(install its package, or put its folder in PYTHONPATH)")
    sys.path.insert(0, str(tmp_path))
    try:  # the module is found, one it imports is not: that is the message, without the hint
        code, err, _ = run_cli(capsys, "-q", "rollout", tiny(tmp_path), "--policy", "needs_a_dependency:make")
    finally:
        sys.path.remove(str(tmp_path))
        sys.modules.pop("needs_a_dependency", None)
    assert code == 2 and err[0].endswith("No module named 'no_such_dependency'"), err


@pytest.mark.slow
def test_a_gpu_per_task_that_the_local_ray_has_not_is_refused_instead_of_waiting_for_ever(tmp_path, capsys):
    pytest.importorskip("ray")
    import ray
    have = 0  # a local Ray counts the machine's GPUs; ask for one more than there are
    try:
        import torch
        have = torch.cuda.device_count()
    except ImportError:
        pass
    recipe = tiny(tmp_path, policy="random", num_gpus=have + 1)
    code, err, _ = run_cli(capsys, "-q", "rollout", recipe, "--executor", "ray", "--limit", "1")
    assert code == 2 and len(err) == 1, err
    assert f"dagger.num_gpus: each task asks for {have + 1} GPU, and the local Ray started here has {have}" in err[0]
    assert not (tmp_path / "out").exists() and not ray.is_initialized()


@pytest.mark.parametrize("kind", ["straight", "high_step"])
def test_the_expert_climbs_stairs_to_a_goal_upstairs_and_an_unreachable_goal_is_refused(tmp_path, capsys,
                                                                                        scene_floors, kind):
    scenes_root, episodes_dir, *_ = scene_floors[kind]
    inputs = {"format": "r2r_ce", "path": str(episodes_dir), "split": "floors", "scenes_root": str(scenes_root),
              "up_axis": "y"}
    recipe = small_recipe(tmp_path, {**TINY, "inputs": inputs, "dagger.policy": "expert", "dagger.p": 0.0})
    code, err, _ = run_cli(capsys, "-q", "build", recipe)
    if kind == "straight":  # the goal is a floor up: the stairs link the floors
        assert code == 0, err
        for row in rollout_rows(tmp_path / "out"):
            assert row["success"] == 1 and row["spl"] >= 0.95 and np.reshape(row["path"], (-1, 3))[:, 1].max() > 2.5
    else:  # a step higher than the agent climbs: no finite metric, nothing for the expert to follow
        assert code == 2 and len(err) == 1, err
        assert "goals: the goal cannot be reached from the start over the scene's walkable floor" in err[0]
        assert "dagger.agent.max_climb_m 0.2 m" in err[0] and not (tmp_path / "out").exists()


def test_the_perturbed_policy_s_settings_are_checked_as_the_recovery_section_s(tmp_path, capsys):
    recipe = tiny(tmp_path, policy="perturbed", round=2, policy_settings={"beta": 7, "deviations": ["bogus"]})
    code, err, _ = run_cli(capsys, "-q", "rollout", recipe)
    assert code == 2 and len(err) == 1, err
    assert "policy 'perturbed' did not start with dagger.policy_settings" in err[0]
    assert "beta: must be >= 0 and <= 1, got 7" in err[0] and "deviations[0]: expected one of 'wrong_turn'" in err[0]
    assert not (tmp_path / "out").exists()


def test_a_policy_names_the_images_it_observes_as_a_set_or_one_name():
    from dataforge.policies import observes

    class Policy:
        def reset(self, episode):
            pass

        def act(self, observations):
            return [0 for _ in observations]

    one, two, unknown = Policy(), Policy(), Policy()
    one.observes, two.observes, unknown.observes = "depth", {"rgb", "frames"}, ("rgb", "sound")
    assert observes(one) == {"depth"} and observes(two) == {"rgb", "frames"} and observes(Policy()) == {"rgb"}
    with pytest.raises(ValueError, match=r"observes unknown images \['sound'\]"):
        observes(unknown)
