"""Primitive actions along an episode's reference path when there is no ground truth.

The follower turns toward the next waypoint one turn step at a time until it faces it within half a turn
step, moves forward one step, and moves on to the next waypoint once it is within ``waypoint_radius``
(horizontally, so stairs do not stall it). It stops after the last waypoint (the goal), or when it runs
out of steps. It sees no walls: the reference path is assumed to be free space, as R2R-CE's is. Its feet are
at the height of the path under it, or, given the scene's floor (``floor_heights``, e.g. a recovery
``Collider``'s), on the floor under it: a path drawn through the middle of stair treads cuts through their
edges, and a camera at sensor height over it would sit inside a step.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Callable

import numpy as np

from dataforge.actions import FORWARD, LEFT, RIGHT, STOP
from dataforge.geometry import Pose, forward_vector, wrap_angle, yaw_of_direction
from dataforge.trajectories.episode import Episode

MAX_STEPS = 500  # VLN-CE's episode step limit


def follow_reference_path(episode: Episode, forward_step: float | None = None, turn_deg: float | None = None,
                          waypoint_radius: float | None = None, max_steps: int = MAX_STEPS,
                          floor_heights: Callable[[np.ndarray], np.ndarray] | None = None) -> Episode:
    """A copy of ``episode`` whose ``actions`` and ``poses`` (pose before each action) follow its reference
    path (then its goal, when the path does not end there), with ``source="follower"``.

    ``forward_step`` (metres) and ``turn_deg`` default to the episode's action space, ``waypoint_radius``
    to one forward step; at most ``max_steps`` actions, the last one STOP. The agent's height is
    interpolated along the path segment it is on, then put on the floor when ``floor_heights`` is given
    (points (N, 3) -> (N,) the floor's height near each, nan where there is none): ValueError naming the
    step whose pose has no floor under it.
    """
    forward_step = episode.forward_step_m if forward_step is None else forward_step
    turn_deg = episode.turn_step_deg if turn_deg is None else turn_deg
    radius = forward_step if waypoint_radius is None else waypoint_radius
    waypoints = path_to_goal(episode)
    turn = math.radians(turn_deg)
    position, yaw = episode.start.position.copy(), episode.start.yaw
    segment_start, target = position.copy(), 0
    actions, poses = [], []
    while len(actions) < max_steps - 1:
        while target < len(waypoints) and horizontal_distance(position, waypoints[target]) < radius:
            segment_start, target = waypoints[target], target + 1
        if target == len(waypoints):
            break
        poses.append(Pose(position, yaw))
        bearing = wrap_angle(yaw_of_direction(waypoints[target] - position) - yaw)
        if abs(bearing) > turn / 2:
            actions.append(LEFT if bearing > 0 else RIGHT)
            yaw += turn if bearing > 0 else -turn
        else:
            actions.append(FORWARD)
            position = position + forward_step * forward_vector(yaw)
            position[1] = height_along(position, segment_start, waypoints[target])
    poses.append(Pose(position, yaw))
    actions.append(STOP)
    if floor_heights is not None:
        poses = on_floor(episode, poses, floor_heights)
    return dataclasses.replace(episode, actions=tuple(actions), poses=tuple(poses), locations=None,
                               forward_step_m=forward_step, turn_step_deg=turn_deg, source="follower")


def on_floor(episode: Episode, poses: list[Pose], floor_heights) -> list[Pose]:
    """``poses`` with their feet at the height ``floor_heights`` gives under them."""
    positions = np.array([p.position for p in poses], dtype=np.float64)
    heights = np.asarray(floor_heights(positions), dtype=np.float64)
    missing = np.flatnonzero(~np.isfinite(heights))
    if missing.size:
        k = int(missing[0])
        raise ValueError(f"episode {episode.episode_id}: step {k}: no floor under the follower at "
                         f"({', '.join(f'{v:.2f}' for v in positions[k])})")
    positions[:, 1] = heights
    return [Pose(p, pose.yaw) for p, pose in zip(positions, poses)]


def path_to_goal(episode: Episode) -> np.ndarray:
    """(W, 3) the reference path, ending at the goal."""
    path, goal = episode.reference_path, episode.goal
    if goal is None:
        raise ValueError(f"episode {episode.episode_id} has neither a reference path nor a goal to follow")
    if len(path) and np.linalg.norm(path[-1] - goal) < 1e-6:
        return path
    return np.vstack([path, goal])


def horizontal_distance(a: np.ndarray, b: np.ndarray) -> float:
    return math.hypot(float(a[0] - b[0]), float(a[2] - b[2]))


def height_along(position: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    """The height of segment ``a``-``b`` at the horizontal projection of ``position`` onto it."""
    ab = (b - a)[[0, 2]]
    length2 = float(ab @ ab)
    s = 0.0 if length2 == 0.0 else float(np.clip((position - a)[[0, 2]] @ ab / length2, 0.0, 1.0))
    return float(a[1] + s * (b[1] - a[1]))
