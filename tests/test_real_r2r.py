"""The real R2R-CE val_seen split (skipped when absent): parsing, replay, labels and the follower."""
import gzip
import json

import numpy as np
import pyarrow as pa

from dataforge.actions import FORWARD, merge
from dataforge.samples import EXTRA_FEATURES, extra_values
from dataforge.shards import arrow_schema
from dataforge.steps import step_samples
from dataforge.trajectories import dead_reckon, follow_reference_path, pose_arrays, read_episodes, replay


def by_id(episodes, episode_id):
    return next(ep for ep in episodes if ep.episode_id == episode_id)


def location_indices(actions) -> np.ndarray:
    """Index of the pose before each logged location: the start and the pose after each forward."""
    return np.concatenate([[0], np.flatnonzero(np.asarray(actions) == FORWARD) + 1])


def test_every_val_seen_episode_parses_with_its_ground_truth(traj_r2r_ce_dir, traj_val_seen):
    raw = json.loads(gzip.open(traj_r2r_ce_dir / "val_seen" / "val_seen.json.gz").read())
    assert len(traj_val_seen) == len(raw["episodes"]) == 778
    assert all(ep.actions is not None and ep.locations is not None for ep in traj_val_seen)
    assert len({ep.episode_id for ep in traj_val_seen}) == 778
    assert {ep.split for ep in traj_val_seen} == {"val_seen"} and {ep.goal_radius for ep in traj_val_seen} == {3.0}
    assert [ep.episode_id for ep in read_episodes("r2r_ce", traj_r2r_ce_dir / "val_seen")][:3] == [
        ep.episode_id for ep in traj_val_seen[:3]]


def test_instruction_tokens_are_kept_when_asked_and_fit_their_column(traj_r2r_ce_dir, traj_val_seen):
    raw = json.loads(gzip.open(traj_r2r_ce_dir / "val_seen" / "val_seen.json.gz").read())["episodes"]
    assert not any("instruction_tokens" in ep.extra for ep in traj_val_seen)  # only when asked
    episodes = list(read_episodes("r2r_ce", traj_r2r_ce_dir, split="val_seen",
                                  instruction_fields=["instruction_tokens"]))
    assert [ep.extra["instruction_tokens"] for ep in episodes] == [r["instruction"]["instruction_tokens"]
                                                                   for r in raw]
    assert {len(ep.extra["instruction_tokens"]) for ep in episodes} == {200}  # VLN-CE pads them to 200
    columns = ("instruction_tokens", "geodesic_distance")
    table = pa.Table.from_pylist([extra_values(ep, columns) for ep in episodes],
                                 schema=arrow_schema(EXTRA_FEATURES[name] for name in columns))
    assert table.column("instruction_tokens").type == pa.list_(pa.int64())
    assert table.column("geodesic_distance").null_count == 0


def test_replayed_positions_are_the_logged_locations(traj_val_seen):
    errors = np.concatenate([
        np.linalg.norm(pose_arrays(replay(ep))[0][location_indices(ep.actions)] - ep.locations, axis=1)
        for ep in traj_val_seen])
    share = float(np.mean(errors < 0.02))
    print(f"\nreplay: {share:.1%} of {errors.size} logged locations within 2 cm")
    assert share == 1.0


def test_dead_reckoning_drifts_only_where_the_agent_slid_or_climbed(traj_val_seen):
    full, horizontal, straight = [], [], []
    for ep in traj_val_seen:
        positions, yaws = pose_arrays(dead_reckon(ep.start, ep.actions, 0.25, 15.0))
        error = positions[location_indices(ep.actions)] - ep.locations
        full.append(np.linalg.norm(error, axis=1))
        horizontal.append(np.linalg.norm(error[:, [0, 2]], axis=1))
        # each logged forward step against one dead-reckoned step from the same pose
        forwards = np.flatnonzero(np.asarray(ep.actions) == FORWARD)
        expected = 0.25 * np.stack([-np.sin(yaws[forwards]), np.zeros(len(forwards)), -np.cos(yaws[forwards])], 1)
        straight.append(np.linalg.norm((np.diff(ep.locations, axis=0) - expected)[:, [0, 2]], axis=1) < 0.02)
    full_share, horizontal_share = np.mean(np.concatenate(full) < 0.02), np.mean(np.concatenate(horizontal) < 0.02)
    episode_share = np.mean([(e < 0.02).all() for e in full])
    straight_share = np.mean(np.concatenate(straight))
    print(f"\ndead reckoning: {full_share:.1%} of locations within 2 cm ({horizontal_share:.1%} horizontally), "
          f"{episode_share:.1%} of episodes entirely; {straight_share:.1%} of forward steps are straight "
          "0.25 m steps along the replayed heading")
    # the turns are right: almost every logged step goes exactly where the replayed heading points ...
    assert straight_share > 0.95
    # ... and the rest is sliding and stairs, which only the logged locations capture
    assert full_share < horizontal_share < 1.0


def test_episode_457_merges_into_hand_checked_steps(traj_r2r_ce_dir, traj_val_seen):
    raw = json.loads(gzip.open(traj_r2r_ce_dir / "val_seen" / "val_seen_gt.json.gz").read())["457"]["actions"]
    assert raw == [2] * 12 + [1] * 21 + [2] * 6 + [1] * 10 + [2, 1, 0]
    samples = step_samples(by_id(traj_val_seen, "457"))
    assert len(samples) == 20
    assert [s.action.text for s in samples] == (
        ["turn left 45 degrees"] * 4 + ["move forward 75 cm"] * 7 + ["turn left 45 degrees"] * 2
        + ["move forward 75 cm"] * 3 + ["move forward 25 cm", "turn left 15 degrees", "move forward 25 cm", "stop"])
    assert [label.text for label in samples[16].labels] == ["move forward 25 cm", "turn left 15 degrees",
                                                          "move forward 25 cm"]
    assert [label.text for label in samples[18].labels] == ["move forward 25 cm", "stop", "stop"]
    assert samples[4].action.start == 12 and samples[4].pose == replay(by_id(traj_val_seen, "457"))[12]


def test_episode_623_is_23_forwards(traj_val_seen):
    ep = by_id(traj_val_seen, "623")
    assert ep.actions == (1,) * 23 + (0,)
    assert [m.text for m in merge(ep.actions)] == ["move forward 75 cm"] * 7 + ["move forward 50 cm", "stop"]


def test_episode_101_merges_into_hand_checked_steps(traj_val_seen):
    ep = by_id(traj_val_seen, "101")
    runs = [(3, 4), (1, 3), (2, 1), (1, 1), (3, 1), (1, 1), (2, 6), (1, 1), (3, 3), (1, 2), (2, 1), (1, 2), (2, 1),
            (1, 4), (2, 1), (1, 5), (3, 1), (1, 3), (3, 1), (1, 3), (3, 2), (1, 3), (3, 1), (1, 4), (3, 1), (1, 4),
            (3, 1), (1, 8), (2, 1), (1, 5), (0, 1)]
    assert ep.actions == tuple(a for a, n in runs for _ in range(n))
    f, r, left = "move forward {} cm", "turn right {} degrees", "turn left 15 degrees"
    expected = [r.format(45), r.format(15), f.format(75), left, f.format(25), r.format(15), f.format(25),
                "turn left 45 degrees", "turn left 45 degrees", f.format(25), r.format(45), f.format(50), left,
                f.format(50), left, f.format(75), f.format(25), left, f.format(75), f.format(50), r.format(15),
                f.format(75), r.format(15), f.format(75), r.format(30), f.format(75), r.format(15), f.format(75),
                f.format(25), r.format(15), f.format(75), f.format(25), r.format(15), f.format(75), f.format(75),
                f.format(50), left, f.format(75), f.format(50), "stop"]
    samples = step_samples(ep)
    assert len(samples) == 40
    assert [s.action.text for s in samples] == expected
    assert samples[39].history == (0, 5, 11, 16, 22, 27, 33, 38)  # linspace(0, 38, 8) rounded


def test_follower_reaches_the_goal_without_ground_truth(traj_val_seen):
    distances, steps = [], []
    for ep in traj_val_seen:
        followed = follow_reference_path(ep)
        distances.append(float(np.linalg.norm(followed.poses[-1].position - ep.goal)))
        steps.append((len(followed.actions), len(ep.actions)))
    distances, steps = np.array(distances), np.array(steps)
    share = float(np.mean(distances <= 3.0))
    print(f"\nfollower: {share:.1%} of {len(distances)} episodes stop within 3 m of the goal (median "
          f"{np.median(distances):.2f} m, max {distances.max():.2f} m); median {np.median(steps[:, 0]):.0f} "
          f"actions vs {np.median(steps[:, 1]):.0f} in the ground truth")
    assert share >= 0.9
    assert np.all(steps[:, 0] < 500)  # nobody ran into the step cap
