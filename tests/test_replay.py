import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dataforge.actions import FORWARD, LEFT, LOOK_DOWN, LOOK_UP, RIGHT, STOP
from dataforge.recipe import ActionsConfig
from dataforge.errors import InputError
from dataforge.geometry import Pose
from dataforge.steps import step_samples
from dataforge.trajectories import (Episode, FieldError, dead_reckon, follow_reference_path, infer_actions,
                                    pose_arrays, replay)

START = Pose([1.0, 0.5, 2.0], 0.0)  # facing -Z


def episode(**fields) -> Episode:
    base = dict(episode_id="e1", trajectory_id="t1", scene_id="mp3d/s/s.glb", split="test", instruction="go",
                start=START)
    return Episode(**{**base, **fields})


def test_dead_reckoning_moves_along_the_heading_and_turns_left_positive():
    poses = dead_reckon(START, [FORWARD, LEFT, LEFT, FORWARD, RIGHT, STOP], forward_step=0.25, turn_deg=45)
    positions, yaws = pose_arrays(poses)
    # two 45 degree left turns from -Z face -X
    np.testing.assert_allclose(positions, [[1, 0.5, 2], [1, 0.5, 1.75], [1, 0.5, 1.75], [1, 0.5, 1.75],
                                           [0.75, 0.5, 1.75], [0.75, 0.5, 1.75]], atol=1e-12)
    np.testing.assert_allclose(np.degrees(yaws), [0, 0, 45, 90, 90, 45], atol=1e-9)


def test_looks_pitch_in_whole_tilts_and_leave_the_body_where_it_is():
    actions = [LOOK_UP, LOOK_UP, LOOK_UP, FORWARD, LOOK_DOWN, LOOK_DOWN, LEFT, LOOK_DOWN, LOOK_DOWN, STOP]
    poses = dead_reckon(START, actions, forward_step=0.25, turn_deg=30, tilt_deg=30)
    assert [round(math.degrees(p.pitch), 9) for p in poses] == [0, 30, 60, 90, 90, 60, 30, 30, 0, -30]
    assert poses[8].pitch == 0.0  # exactly level again: the camera is then the level one
    positions, yaws = pose_arrays(poses)
    np.testing.assert_allclose(positions[4], [1, 0.5, 1.75], atol=1e-12)  # forward along the heading, not up
    np.testing.assert_allclose(np.degrees(yaws), [0] * 7 + [30] * 3, atol=1e-9)
    body_only = dead_reckon(START, [a if a not in (LOOK_UP, LOOK_DOWN) else STOP for a in actions], 0.25, 30)
    assert [(p.position.tolist(), p.yaw) for p in poses] == [(p.position.tolist(), p.yaw) for p in body_only]


def test_steps_need_the_tilt_step_the_looks_were_recorded_with():
    ep = episode(actions=[LOOK_UP, FORWARD, STOP], turn_step_deg=30.0, tilt_step_deg=30.0)
    assert [s.action.text for s in step_samples(ep)] == ["look up 30 degrees", "move forward 25 cm", "stop"]
    for tilt in (None, 15.0):
        with pytest.raises(InputError) as err:
            step_samples(ep, action_space=ActionsConfig(turn_step_deg=30.0, tilt_step_deg=tilt))
        assert err.value.field == "actions.tilt_step_deg"
    level = episode(actions=[FORWARD, STOP])  # recorded without looks: any tilt step fits
    assert len(step_samples(level, action_space=ActionsConfig(tilt_step_deg=30.0))) == 2


def test_replay_takes_positions_from_the_logged_locations(traj_vlnce_episode):
    _, gt = traj_vlnce_episode(turn_deg=30.0)
    locations = np.array(gt["locations"])
    locations[3:, 1] += 0.1  # a step up the stairs: dead reckoning cannot know it, the log does
    ep = episode(actions=gt["actions"], locations=locations, turn_step_deg=30.0)
    positions, yaws = pose_arrays(replay(ep))
    assert len(positions) == len(ep.actions)
    # pose before each action: F F L F R F STOP -> locations 0 1 2 2 3 3 4
    np.testing.assert_array_equal(positions, locations[[0, 1, 2, 2, 3, 3, 4]])
    np.testing.assert_allclose(np.degrees(yaws), [0, 0, 0, 30, 30, 0, 0], atol=1e-9)


def test_replay_without_locations_dead_reckons_with_the_episode_action_space(traj_vlnce_episode):
    _, gt = traj_vlnce_episode(turn_deg=30.0)
    ep = episode(actions=gt["actions"], turn_step_deg=30.0)
    positions, _ = pose_arrays(replay(ep))
    np.testing.assert_allclose(positions[[0, 1, 2, 4, 6]], gt["locations"], atol=1e-12)
    # an explicit turn step overrides the episode's
    positions_15, _ = pose_arrays(replay(ep, turn_deg=15.0))
    assert np.linalg.norm(positions_15[-1] - positions[-1]) > 0.01


def test_replay_returns_explicit_poses_as_given():
    poses = tuple(dead_reckon(START, [LEFT, FORWARD, STOP]))
    assert replay(episode(actions=(LEFT, FORWARD, STOP), poses=poses)) == list(poses)


def test_replay_needs_actions():
    with pytest.raises(ValueError, match="no actions"):
        replay(episode())


@settings(max_examples=100, deadline=None)
@given(st.lists(st.sampled_from([FORWARD, LEFT, RIGHT]), max_size=40), st.sampled_from([15.0, 30.0]))
def test_inferring_actions_inverts_dead_reckoning(actions, turn_deg):
    actions = actions + [STOP]
    assert infer_actions(dead_reckon(START, actions, 0.25, turn_deg), 0.25, turn_deg) == tuple(actions)


def test_inferring_actions_accepts_a_blocked_or_sliding_forward_and_rejects_jumps():
    slid = Pose([1.1, 0.5, 1.9], 0.0)
    assert infer_actions([START, START, slid], 0.25, 15) == (FORWARD, FORWARD, STOP)
    with pytest.raises(FieldError) as err:
        infer_actions([START, Pose([1, 0.5, 2], math.radians(45))], 0.25, 15)
    assert err.value.field == "poses[1]" and "turned 45.0 degrees" in err.value.message
    with pytest.raises(FieldError, match="moved 0.600 m"):
        infer_actions([START, Pose([1, 0.5, 1.4], 0.0)], 0.25, 15)


@pytest.mark.parametrize("fields, field", [
    (dict(actions=(FORWARD,)), "actions[0]"),
    (dict(actions=(STOP, FORWARD, STOP)), "actions[0]"),
    (dict(actions=()), "actions"),
    (dict(actions=(FORWARD, STOP), locations=[[1, 0.5, 2]]), "locations"),
    (dict(actions=(FORWARD, STOP), locations=[[1, 0.6, 2], [1, 0.5, 1.75]]), "locations[0]"),
    (dict(actions=(FORWARD, STOP), locations=[[1, 0.5, 2], [1, 0.5, 1.4]]), "locations[1]"),
    (dict(locations=[[1, 0.5, 2]]), "locations"),
    (dict(actions=(LEFT, STOP), poses=(START,)), "poses"),
    (dict(actions=(LEFT, STOP), poses=(START, START)), "poses[1]"),
    (dict(actions=(STOP,), poses=(Pose([1, 0.5, 2], 1.0),)), "poses[0]"),
])
def test_episode_rejects_inconsistent_motion(fields, field):
    with pytest.raises(FieldError) as err:
        episode(**fields)
    assert err.value.field == field


def test_episode_arrays_are_read_only_float64(traj_vlnce_episode):
    _, gt = traj_vlnce_episode()
    ep = episode(actions=gt["actions"], locations=gt["locations"], turn_step_deg=30.0, goals=[[0, 0, 0]])
    assert ep.locations.dtype == np.float64 and ep.locations.shape == (5, 3)
    assert ep.goals.shape == (1, 3) and ep.reference_path.shape == (0, 3)
    with pytest.raises(ValueError):
        ep.locations[0, 0] = 5.0
    assert ep.scan == "s"


def test_follower_walks_the_reference_path_and_stops_at_the_goal():
    path = np.array([[1.0, 0.5, 2.0], [1.0, 0.5, 0.0], [-1.0, 0.5, 0.0]])  # 2 m ahead, then 2 m to the left
    followed = follow_reference_path(episode(reference_path=path, goals=path[-1:]))
    assert followed.source == "follower" and followed.actions[-1] == STOP
    assert followed.actions[:8] == (FORWARD,) * 8
    assert followed.actions[8:14] == (LEFT,) * 6  # 90 degrees in 15 degree steps
    assert np.linalg.norm(followed.poses[-1].position - path[-1]) < 0.25
    assert len(followed.poses) == len(followed.actions)
    assert replay(followed) == list(followed.poses)


def test_follower_interpolates_the_height_along_a_ramp():
    path = np.array([[0.0, 0.0, 0.0], [0.0, 1.0, -4.0]])
    followed = follow_reference_path(episode(start=Pose(path[0], 0.0), reference_path=path))
    positions, _ = pose_arrays(followed.poses)
    np.testing.assert_allclose(positions[:, 1], -positions[:, 2] / 4.0, atol=1e-12)
    assert positions[-1, 1] > 0.9


def test_follower_uses_the_turn_step_and_honours_the_step_cap():
    path = np.array([[1.0, 0.5, 2.0], [0.9, 0.5, 4.0]])  # behind the agent, a little to its left
    ep = episode(reference_path=path)
    assert follow_reference_path(ep, turn_deg=30.0).actions[:7] == (LEFT,) * 6 + (FORWARD,)
    assert follow_reference_path(ep).actions[:13] == (LEFT,) * 12 + (FORWARD,)
    capped = follow_reference_path(ep, max_steps=5)
    assert len(capped.actions) == 5 and capped.actions[-1] == STOP


def test_follower_needs_a_path_or_a_goal():
    with pytest.raises(ValueError, match="neither a reference path nor a goal"):
        follow_reference_path(episode())


def test_step_samples_pose_labels_and_history():
    ep = episode(actions=(LEFT,) * 4 + (FORWARD,) * 2 + (STOP,))
    samples = step_samples(ep, future_actions=2, history_frames=8)
    assert [s.action.text for s in samples] == ["turn left 45 degrees", "turn left 15 degrees",
                                                "move forward 50 cm", "stop"]
    assert [s.step for s in samples] == [0, 1, 2, 3] and {s.num_steps for s in samples} == {4}
    assert [[label.text for label in s.labels] for s in samples][1:3] == [
        ["turn left 15 degrees", "move forward 50 cm"], ["move forward 50 cm", "stop"]]
    assert samples[2].pose == replay(ep)[4]  # merged step 2 starts at primitive 4
    assert math.isclose(math.degrees(samples[2].pose.yaw), 60.0)
    assert [s.history for s in samples] == [(), (0,), (0, 1), (0, 1, 2)]
    assert all(s.labels[0] is s.action for s in samples)


def test_step_samples_follow_the_episode_action_space_and_reject_a_different_one():
    ep = episode(actions=(LEFT,) * 3 + (STOP,), turn_step_deg=30.0)
    assert step_samples(ep)[0].action.text == "turn left 90 degrees"
    with pytest.raises(InputError, match="turn_step_deg"):
        step_samples(ep, action_space=ActionsConfig(turn_step_deg=15.0))
    with pytest.raises(InputError, match="follow_reference_path"):
        step_samples(dataclasses.replace(ep, actions=None))
