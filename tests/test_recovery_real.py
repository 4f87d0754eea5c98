"""The oracle on the real R2R-CE val_seen episodes (skipped when absent), in stand-in scenes: there are no
Matterport meshes here, so each episode gets a scene that encloses its reference path.

The stand-in is a floor heightfield over the path's bounding box, MARGIN beyond it, with 4 walls around it:
the height of each vertex is that of the nearest point of the densely resampled reference path, smoothed
with a Gaussian of SMOOTHING metres so that where two stretches of path at different heights lie side by
side the floor ramps between them instead of dropping (a step the agent could not climb).
"""
import numpy as np
import pytest
from scipy.ndimage import gaussian_filter
from scipy.spatial import cKDTree

from dataforge.recovery import Collider, Oracle
from dataforge.recovery.oracle import resample_path
from dataforge.scenes import MeshPart, Scene
from dataforge.trajectories.follower import path_to_goal

MARGIN, CELL, SMOOTHING, WALL_HEIGHT = 1.5, 0.1, 0.3, 3.0


def stand_in_scene(episode) -> Scene:
    """A walled floor that follows the heights of ``episode``'s reference path (see the module docstring)."""
    path, _ = resample_path(path_to_goal(episode), 0.05)
    low, high = path[:, [0, 2]].min(axis=0) - MARGIN, path[:, [0, 2]].max(axis=0) + MARGIN
    xs, zs = np.arange(low[0], high[0] + CELL, CELL), np.arange(low[1], high[1] + CELL, CELL)
    gx, gz = np.meshgrid(xs, zs, indexing="ij")
    _, nearest = cKDTree(path[:, [0, 2]]).query(np.stack([gx.ravel(), gz.ravel()], axis=1))
    heights = gaussian_filter(path[nearest, 1].reshape(gx.shape), SMOOTHING / CELL, mode="nearest")
    index = np.arange(gx.size).reshape(gx.shape)
    a, b, c, d = index[:-1, :-1].ravel(), index[1:, :-1].ravel(), index[1:, 1:].ravel(), index[:-1, 1:].ravel()
    vertices = [np.stack([gx.ravel(), heights.ravel(), gz.ravel()], axis=1)]
    faces = [np.stack([a, d, c], axis=1), np.stack([a, c, b], axis=1)]
    bottom, top = heights.min() - 1.0, heights.max() + WALL_HEIGHT
    corners = [(xs[0], zs[0]), (xs[-1], zs[0]), (xs[-1], zs[-1]), (xs[0], zs[-1])]
    for (x0, z0), (x1, z1) in zip(corners, corners[1:] + corners[:1]):
        first = sum(len(v) for v in vertices)
        vertices.append(np.array([[x0, bottom, z0], [x1, bottom, z1], [x1, top, z1], [x0, top, z0]]))
        faces.append(first + np.array([[0, 1, 2], [0, 2, 3]]))
    return Scene([MeshPart(np.concatenate(vertices).astype(np.float32), np.concatenate(faces).astype(np.int32),
                           np.full(3, 128, np.uint8))], path=f"stand-in for episode {episode.episode_id}")


def walk_unperturbed(oracle, start, max_steps=500):
    """The oracle's own walk from ``start``: its actions and final pose."""
    pose, progress, actions = start, 0, []
    while len(actions) < max_steps:
        action, progress = oracle.act(pose, progress)
        actions.append(action)
        if action == 0:
            break
        pose = oracle.step(pose, action)
    return actions, pose


@pytest.mark.slow
def test_the_oracle_ends_where_the_ground_truth_does_on_val_seen(traj_val_seen):
    episodes = traj_val_seen[::7][:100]   # a deterministic spread over the split
    gaps, to_goal, climbed, steps = [], [], [], []
    for episode in episodes:
        actions, end = walk_unperturbed(Oracle(episode, Collider(stand_in_scene(episode)), stop_radius_m=0.5),
                                        episode.start)
        gaps.append(np.linalg.norm(end.position - episode.locations[-1]))
        to_goal.append(np.linalg.norm(end.position - episode.goal) if actions[-1] == 0 else np.inf)
        climbed.append(abs(end.position[1] - episode.locations[-1, 1]))
        steps.append((len(actions), len(episode.actions)))
    gaps, to_goal, steps = np.array(gaps), np.array(to_goal), np.array(steps)
    share = float(np.mean(gaps <= episodes[0].goal_radius))
    print(f"\noracle on {len(episodes)} val_seen episodes (stand-in scenes): {share:.0%} end within 3 m of the "
          f"ground truth's end (median {np.median(gaps):.2f} m, max {gaps.max():.2f} m); {np.mean(to_goal <= 0.5):.0%}"
          f" stop within 0.5 m of the goal; final height within 0.1 m of the ground truth's on "
          f"{np.mean(np.array(climbed) <= 0.1):.0%}; {steps[:, 0].sum()} primitives vs {steps[:, 1].sum()} in the "
          "ground truth")
    assert share >= 0.95
    assert np.mean(to_goal <= 0.5) >= 0.95
