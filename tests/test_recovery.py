"""Recovery data: collision-aware motion, the oracle, and perturbed rollouts labelled by it, in box scenes and
in the demo house."""
import dataclasses
import math
import os
import subprocess
import sys

import numpy as np
import open3d as o3d
import pytest
import trimesh

from dataforge.actions import FORWARD, KINDS, LEFT, RIGHT, STOP
from dataforge.errors import InputError
from dataforge.geometry import Pose
from dataforge.recipe import DEVIATIONS, ActionsConfig, AgentConfig, RecipeError, RecoveryConfig, recipe_from_dict
from dataforge.recovery import (Collider, Oracle, RecoveryStats, recovery_rollouts, recovery_step_samples,
                                rollout_rng)
from dataforge.scenes import load_scene, resolve_scene_path
from dataforge.synthetic import make_house
from dataforge.synthetic.layout import rect_distances
from dataforge.trajectories import read_episodes
from tests.scene_helpers import box_scene

FACING_PLUS_X = -math.pi / 2   # forward is (-sin yaw, 0, -cos yaw)


def in_words(actions: list[int]) -> list[str]:
    """Primitive actions merged and worded by hand from the default wording: a run of one action merges up to
    three primitives of 25 cm / 15 degrees, and a stop stands alone and ends the list."""
    words = {FORWARD: ("move forward", "cm", 25), LEFT: ("turn left", "degrees", 15),
             RIGHT: ("turn right", "degrees", 15)}
    labels, i = [], 0
    while i < len(actions) and actions[i] != STOP:
        run = 1
        while run < 3 and i + run < len(actions) and actions[i + run] == actions[i]:
            run += 1
        verb, unit, amount = words[actions[i]]
        labels.append(f"{verb} {amount * run} {unit}")
        i += run
    return labels + ["stop"] * (i < len(actions))


def first_three_in_words(plan: list[int]) -> list[str]:
    """The three labels a step predicts from the oracle's primitive plan: padded with stop past its end."""
    return (in_words(plan) + ["stop"] * 3)[:3]


# ---------------------------------------------------------------------------------------------- box scenes

WALL = ((1.0, 0.0, -3.0), (1.2, 2.5, 3.0))   # its face toward the agent is x = 1


def walk(collider, position, yaw, steps):
    positions = [np.asarray(position, dtype=np.float64)]
    for _ in range(steps):
        positions.append(collider.forward(positions[-1][None], [yaw], 0.25)[0])
    return np.array(positions)


def test_a_blocked_step_stays_put_a_radius_or_more_from_the_wall():
    collider = Collider(box_scene(WALL), AgentConfig(radius_m=0.1, height_m=1.5, slide=False))
    xs = walk(collider, (0.0, 0.0, 0.0), FACING_PLUS_X, 6)[:, 0]
    np.testing.assert_allclose(xs, [0.0, 0.25, 0.5, 0.75, 0.75, 0.75, 0.75], atol=1e-6)


def test_a_step_straight_into_a_wall_slides_up_to_contact():
    collider = Collider(box_scene(WALL), AgentConfig(radius_m=0.1, height_m=1.5, slide=True))
    end = walk(collider, (0.0, 0.0, 0.3), FACING_PLUS_X, 6)[-1]
    assert 0.898 <= end[0] <= 0.9 and end[2] == pytest.approx(0.3) and end[1] == pytest.approx(0.0, abs=1e-6)


@pytest.mark.parametrize("slide", [True, False])
def test_a_step_at_45_degrees_slides_along_the_wall_or_stops(slide):
    collider = Collider(box_scene(WALL), AgentConfig(radius_m=0.18, height_m=0.88, slide=slide))
    path = walk(collider, (0.5, 0.0, 0.0), -math.pi / 4, 8)   # heading (+x, -z) diagonally
    assert np.all(path[:, 0] <= 1.0 - 0.18 + 1e-6)
    if slide:  # against the wall only the tangential 0.25 * sin(45 degrees) of each step is left
        assert path[-1, 0] == pytest.approx(0.82, abs=2e-3)
        np.testing.assert_allclose(np.diff(path[-4:, 2]), -0.25 * math.sqrt(0.5), atol=1e-3)
    else:
        np.testing.assert_array_equal(path[-1], path[-2])
        assert path[-1, 0] < 0.82


def test_the_agent_climbs_a_low_step_but_not_a_high_one():
    low_step = ((1.0, 0.0, -1.0), (3.0, 0.15, 1.0))
    high_step = ((1.0, 0.0, -1.0), (3.0, 0.3, 1.0))
    up = walk(Collider(box_scene(low_step)), (0.0, 0.0, 0.0), FACING_PLUS_X, 8)
    assert up[-1, 1] == pytest.approx(0.15, abs=1e-5) and up[-1, 0] == pytest.approx(2.0)
    assert np.all(up[up[:, 0] < 1.0, 1] == pytest.approx(0.0, abs=1e-5))
    blocked = walk(Collider(box_scene(high_step), AgentConfig(slide=False)), (0.0, 0.0, 0.0), FACING_PLUS_X, 8)
    assert blocked[-1, 0] == pytest.approx(0.75) and blocked[-1, 1] == pytest.approx(0.0, abs=1e-5)


def test_the_agent_walks_up_stairs_of_risers_below_max_climb():
    stairs = [((1.0 + 0.3 * k, 0.0, -1.0), (4.0, 0.17 * (k + 1), 1.0)) for k in range(6)]
    path = walk(Collider(box_scene(*stairs)), (0.0, 0.0, 0.0), FACING_PLUS_X, 14)
    assert path[-1, 1] == pytest.approx(6 * 0.17, abs=1e-5)
    assert np.all(np.diff(path[:, 1]) <= 0.2 + 1e-6)


def test_the_agent_does_not_step_off_the_edge_of_the_floor():
    collider = Collider(box_scene(), AgentConfig(slide=False))
    path = walk(collider, (4.0, 0.0, 0.0), FACING_PLUS_X, 8)
    assert path[-1, 0] == pytest.approx(5.0) and np.isfinite(collider.floor_heights(path)).all()


def test_turning_in_contact_with_a_wall_only_changes_the_yaw():
    collider = Collider(box_scene(WALL))
    pose = Pose(walk(collider, (0.0, 0.0, 0.0), FACING_PLUS_X, 6)[-1], FACING_PLUS_X)
    turned = collider.step(pose, LEFT, 0.25, 15.0)
    np.testing.assert_array_equal(turned.position, pose.position)
    assert math.degrees(turned.yaw - pose.yaw) == pytest.approx(15.0)


# ---------------------------------------------------------------------------------------------- demo house

@pytest.fixture(scope="module")
def demo(scene_demo):
    """(scene, episodes, house layout, glb path) of the seed-0 demo house."""
    scenes_root, episodes_dir = scene_demo
    episodes = list(read_episodes("r2r_ce", episodes_dir, split="demo"))
    path = resolve_scene_path(scenes_root, episodes[0].scene_id)
    return load_scene(path), episodes, make_house(0), path


@pytest.fixture(scope="module")
def perturbed(demo):
    """Rollouts with deviations of 6 episodes, 2 each, and their stats."""
    scene, episodes, _, _ = demo
    config = RecoveryConfig(beta=0.3, rollouts=2, seed=0)
    results = [recovery_rollouts(episode, scene, config) for episode in episodes[:6]]
    return [r for rollouts, _ in results for r in rollouts], sum((stats for _, stats in results), RecoveryStats())


def test_the_oracle_alone_walks_every_demo_episode_to_its_goal(demo):
    scene, episodes, _, _ = demo
    lengths = []
    for episode in episodes:
        (rollout,), stats = recovery_rollouts(episode, scene, RecoveryConfig(beta=0.0, rollouts=1))
        assert rollout.labels == rollout.episode.actions and stats.deviation_steps == 0
        assert np.linalg.norm(rollout.episode.poses[-1].position - episode.goal) <= 0.5
        lengths.append((len(rollout.episode.actions), len(episode.actions)))
    ours, gt = np.array(lengths).T
    print(f"\noracle: {ours.sum()} primitives for the 12 demo episodes, ground truth {gt.sum()}")
    assert np.all((ours >= 0.5 * gt) & (ours <= 1.5 * gt))


def test_recorded_poses_keep_a_radius_clear_of_the_mesh_and_outside_all_geometry(demo, perturbed):
    _, _, house, path = demo
    rollouts, _ = perturbed
    positions = np.array([p.position for r in rollouts for p in r.episode.poses])
    # independent of the motion code: trimesh loads the glb, open3d measures plain 3D distances
    mesh = trimesh.load(path, force="mesh")
    check = o3d.t.geometry.RaycastingScene()
    check.add_triangles(o3d.core.Tensor(np.asarray(mesh.vertices, np.float32)),
                        o3d.core.Tensor(np.asarray(mesh.faces, np.uint32)))
    heights = np.linspace(0.2 + 0.1, 1.5, 27)   # above the climb height by more than the radius: no floor
    points = (positions[:, None, :] + heights[None, :, None] * [0.0, 1.0, 0.0]).reshape(-1, 3)
    distance = check.compute_distance(o3d.core.Tensor(points.astype(np.float32))).numpy()
    print(f"\n{len(positions)} recorded poses: nearest geometry {distance.min():.4f} m (radius 0.1)")
    assert distance.min() >= 0.1 - 1e-3
    floor_xz = positions[:, [0, 2]]
    assert all(house.room_of(p) >= 0 for p in floor_xz)
    assert rect_distances(floor_xz, house.obstacles()).min() > 0.0   # inside no wall or furniture footprint
    np.testing.assert_allclose(positions[:, 1], 0.0, atol=1e-5)


def test_the_rollouts_deviate_and_the_oracle_brings_every_one_back_to_the_goal(demo, perturbed):
    scene, episodes, _, _ = demo
    rollouts, stats = perturbed
    goals = {e.episode_id: e.goal for e in episodes}
    kinds = {k for r in rollouts for k in r.deviations if k}
    share = stats.kept / stats.attempted
    print(f"\nrecovery: {stats.kept} of {stats.attempted} rollouts reach the goal ({share:.0%}); "
          f"{stats.deviation_steps} of {stats.steps} primitives deviate from the oracle; kinds {sorted(kinds)}")
    assert share >= 0.9 and kinds == set(DEVIATIONS)
    assert 0.1 < stats.deviation_steps / stats.steps < 0.6
    for r in rollouts:
        assert np.linalg.norm(r.episode.poses[-1].position - goals[r.episode.extra["recovery_of"]]) <= 0.5


def test_the_oracle_reaches_the_goal_from_poses_just_after_a_deviation(demo, perturbed):
    scene, episodes, _, _ = demo
    rollouts, _ = perturbed
    by_id = {e.episode_id: e for e in episodes}
    starts = [(r, i) for r in rollouts for i in range(1, len(r.labels))
              if r.episode.actions[i - 1] != r.labels[i - 1]][::12]
    reached = 0
    for r, i in starts:
        oracle = Oracle(by_id[r.episode.extra["recovery_of"]], Collider(scene), stop_radius_m=0.5)
        pose, progress, actions = r.episode.poses[i], r.progress[i], []
        while len(actions) < 500:
            action, progress = oracle.act(pose, progress)
            actions.append(action)
            if action == STOP:
                break
            pose = oracle.step(pose, action)
        reached += actions[-1] == STOP and np.linalg.norm(pose.position - oracle.goal) <= 0.5
    print(f"\noracle from {len(starts)} poses just after a deviation: {reached / len(starts):.0%} reach the goal")
    assert len(starts) >= 10 and reached == len(starts)


def test_labels_are_the_oracles_action_at_each_recorded_pose(demo, perturbed):
    scene, episodes, _, _ = demo
    rollouts, _ = perturbed
    by_id = {e.episode_id: e for e in episodes}
    for r in rollouts[:4]:
        episode = r.episode
        fresh = Oracle(by_id[episode.extra["recovery_of"]], Collider(scene), stop_radius_m=0.5)
        for i, pose in enumerate(episode.poses):
            action, progress = fresh.act(pose, r.progress[i])
            assert action == r.labels[i]
            if i + 1 < len(episode.poses):
                assert progress == r.progress[i + 1]
        forwards = [p for p, label in zip(episode.poses, r.labels) if label == FORWARD]
        ends = np.array([p.position + 0.25 * p.heading for p in forwards])
        ends[:, 1] = [p.position[1] for p in forwards]
        starts = np.array([p.position for p in forwards])
        assert fresh.collider.sweep(starts, ends).clear.all()   # the oracle only steps where nothing blocks
        stops = [p for p, label in zip(episode.poses, r.labels) if label == STOP]
        assert all(np.linalg.norm(p.position - fresh.goal) <= 0.5 for p in stops)


def test_step_samples_merge_what_was_done_and_label_it_with_the_oracles_plan(demo, perturbed):
    scene, episodes, _, _ = demo
    rollouts, _ = perturbed
    by_id = {e.episode_id: e for e in episodes}
    space = ActionsConfig(max_merge=3)
    disagreements = 0
    for r in rollouts[:2]:
        samples = recovery_step_samples(r, space, future_actions=3, history_frames=4)
        assert [s.action.text for s in samples] == in_words(r.episode.actions)
        assert samples[-1].action.kind == "stop"
        fresh = Oracle(by_id[r.episode.extra["recovery_of"]], Collider(scene), stop_radius_m=0.5)
        for s in samples[::2]:
            start = s.action.start
            assert s.pose == r.episode.poses[start] and s.episode_id == r.episode.episode_id
            plan = fresh.plan(s.pose, r.progress[start], 10)
            assert [label.text for label in s.labels] == first_three_in_words(plan)
            assert s.labels[0].kind == KINDS[r.labels[start]]
            disagreements += s.labels[0].kind != s.action.kind
    assert disagreements > 0


@pytest.mark.parametrize("kind", DEVIATIONS)
def test_each_deviation_kind_does_what_its_name_says(demo, kind):
    scene, episodes, _, _ = demo
    rollouts, _ = recovery_rollouts(episodes[0], scene,
                                    RecoveryConfig(beta=0.25, deviations=(kind,), rollouts=2, seed=1))
    steps = [(a, label) for r in rollouts for a, label, k in zip(r.episode.actions, r.labels, r.deviations)
             if k is not None]
    assert steps and {k for r in rollouts for k in r.deviations} == {None, kind}
    differing = [(a, label) for a, label in steps if a != label]
    assert differing
    if kind == "wrong_turn":
        assert all(a in (LEFT, RIGHT) for a, _ in steps)
        assert all({a, label} == {LEFT, RIGHT} for a, label in differing if label in (LEFT, RIGHT))
    elif kind == "skipped_turn":
        assert all(a == FORWARD for a, _ in steps) and all(label in (LEFT, RIGHT) for _, label in differing)
    else:   # extra forwards past the oracle's forward run: where it would turn or stop
        assert all(a == FORWARD for a, _ in steps) and all(label != FORWARD for _, label in differing)


def test_a_wider_rxr_ce_agent_turning_30_degrees_reaches_every_goal_and_keeps_clear(demo):
    scene, episodes, _, _ = demo
    rxr_agent = recipe_from_dict({"inputs": {"format": "rxr_ce", "path": "x"}}, ".").recovery.agent
    assert (rxr_agent.radius_m, rxr_agent.height_m) == (0.18, 0.88)  # VLN-CE's RxR task config
    config = RecoveryConfig(beta=0.2, rollouts=1, seed=2, agent=rxr_agent)
    for episode in episodes[6:9]:
        rxr = dataclasses.replace(episode, actions=None, locations=None, turn_step_deg=30.0)
        (rollout,), stats = recovery_rollouts(rxr, scene, config)
        clearance, _ = Collider(scene, rxr_agent).clearance([p.position for p in rollout.episode.poses])
        assert clearance.min() >= rxr_agent.radius_m - 1e-4
        turned = np.degrees(np.diff([p.yaw for p in rollout.episode.poses]))
        assert set(np.round(np.abs(turned[np.abs(turned) > 1]))) <= {30.0, 330.0}


def test_the_same_seed_gives_the_same_rollouts_and_another_seed_different_ones(demo):
    scene, episodes, _, _ = demo

    def run(seed):
        rollouts, _ = recovery_rollouts(episodes[1], scene, RecoveryConfig(beta=0.3, rollouts=2, seed=seed))
        return [(r.episode.actions, r.labels, np.array([p.position for p in r.episode.poses])) for r in rollouts]

    first, again, other = run(5), run(5), run(6)
    for (a, labels, positions), (b, labels_b, positions_b) in zip(first, again):
        assert a == b and labels == labels_b and np.array_equal(positions, positions_b)
    assert [a for a, _, _ in first] != [a for a, _, _ in other]


def test_rollout_seeds_are_the_same_in_a_process_with_another_hash_seed():
    code = ("from dataforge.recovery import rollout_rng; "
            "print(hash('42'), rollout_rng(7, '42', 3).integers(1 << 60, size=3))")
    other_seed = "2" if os.environ.get("PYTHONHASHSEED") == "1" else "1"
    child_hash, child_draws = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True,
        env={**os.environ, "PYTHONHASHSEED": other_seed}).stdout.split(" ", 1)
    assert int(child_hash) != hash("42")   # str hashes differ between the processes ...
    assert child_draws == f"{rollout_rng(7, '42', 3).integers(1 << 60, size=3)}\n"   # ... the draws do not
    assert rollout_rng(7, "42", 3).random() != rollout_rng(7, "42", 4).random()


def test_rollouts_that_run_out_of_steps_are_dropped_and_counted(demo):
    scene, episodes, _, _ = demo
    rollouts, stats = recovery_rollouts(episodes[0], scene, RecoveryConfig(rollouts=3, max_steps=10))
    assert rollouts == [] and stats.attempted == 3 and stats.kept == 0 and stats.dropped == {"max_steps": 3}
    total = stats + recovery_rollouts(episodes[0], scene, RecoveryConfig(rollouts=1, beta=0.0))[1]
    assert total.to_dict()["episodes"] == 2 and total.kept == 1 and total.dropped == {"max_steps": 3}


def test_rollouts_are_recovery_episodes_with_their_own_ids(demo, perturbed):
    _, episodes, _, _ = demo
    rollouts, _ = perturbed
    first = rollouts[0].episode
    parent = next(e for e in episodes if e.episode_id == first.extra["recovery_of"])
    assert first.episode_id == f"{parent.episode_id}-r0" and first.source == "recovery"
    assert first.instruction == parent.instruction and first.trajectory_id == parent.trajectory_id
    assert first.poses[0] == parent.start and first.actions[-1] == STOP and first.locations is None
    assert len(first.poses) == len(first.actions) == len(rollouts[0].labels) == len(rollouts[0].progress)
    assert len({r.episode.episode_id for r in rollouts}) == len(rollouts)


@pytest.mark.parametrize("recovery, field", [
    ({"beta": 1.5}, "recovery.beta"),
    ({"deviations": ["wrong_turn", "moonwalk"]}, "recovery.deviations[1]"),
    ({"rollouts": 0}, "recovery.rollouts"),
    ({"stop_radius_m": -1.0}, "recovery.stop_radius_m"),
    ({"agent": {"radius_m": 0.0}}, "recovery.agent.radius_m"),
    ({"agent": {"height_m": 0.2, "max_climb_m": 0.3}}, "recovery.agent.max_climb_m"),
])
def test_bad_settings_are_refused_by_the_recipe_naming_the_key(recovery, field):
    with pytest.raises(RecipeError) as err:
        recipe_from_dict({"inputs": {"format": "synthetic"}, "recovery": recovery}, ".")
    assert {p.path for p in err.value.problems} == {field}


def test_an_episode_without_a_goal_is_an_input_error(demo):
    scene, episodes, _, _ = demo
    lost = dataclasses.replace(episodes[0], goals=None, reference_path=None, actions=None, locations=None)
    with pytest.raises(InputError, match="episode 1.goals"):
        recovery_rollouts(lost, scene)


def test_rows_at_every_frame_of_a_rollout_are_labelled_with_the_oracles_plan_from_there(demo, perturbed):
    scene, episodes, _, _ = demo
    rollouts, _ = perturbed
    by_id = {e.episode_id: e for e in episodes}
    space = ActionsConfig(max_merge=3)
    r = rollouts[0]
    samples = recovery_step_samples(r, space, future_actions=3, history_frames=4, rows="primitive",
                                    history_source="primitive")
    assert [s.frame for s in samples] == list(range(len(r.episode.actions)))
    fresh = Oracle(by_id[r.episode.extra["recovery_of"]], Collider(scene), stop_radius_m=0.5)
    for s in samples[::3]:
        assert s.pose == r.episode.poses[s.frame]
        plan = fresh.plan(s.pose, r.progress[s.frame], 10)
        assert [label.text for label in s.labels] == first_three_in_words(plan)
        assert s.labels[0].kind == KINDS[r.labels[s.frame]]
