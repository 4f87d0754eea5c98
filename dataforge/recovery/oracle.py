"""The expert of an episode: from any pose, the primitive action toward the rest of the reference path, then
the goal, never through geometry.

The reference path (then the goal) is resampled every PATH_SPACING metres; each point has a cost to go: the
straight-line distance from the agent plus the path length left after it. The oracle keeps its progress
along the path: the index of the farthest point it has come within a forward step of. It heads for the
cheapest point from its progress on that it can reach in a straight line (the swept cylinder is clear and
the floor walkable, see ``Collider.sweep``); on the path that is the farthest point it sees ahead, so it cuts
corners as a shortest-path follower does. When no point ahead is reachable in a straight line it takes the
shortest route to one over the walkable cells of every floor level (``navigation.NavGrid``), and failing that heads back for the cheapest reachable
earlier point.

Toward its target it picks the heading (of those a whole number of turn steps away) nearest the direction of
the target whose forward step is free, and turns toward it one step at a time or goes forward. It stops within
``stop_radius_m`` of the goal, and stops early only when it has no way on. The action and the new progress are
a function of the pose and the progress alone.
"""
from __future__ import annotations

import math

import numpy as np

from dataforge.actions import FORWARD, LEFT, RIGHT, STOP
from dataforge.geometry import Pose, forward_vector, wrap_angle, yaw_of_direction
from dataforge.recovery.motion import Collider
from dataforge.recovery.navigation import CELL_M, NavGrid
from dataforge.trajectories.episode import Episode
from dataforge.trajectories.follower import path_to_goal

PATH_SPACING = 0.25   # metres between resampled path points
SWEEP_BATCH = 4       # candidate points whose straight lines are swept at once


class Oracle:
    """The expert of ``episode`` moving with ``collider``'s body; step sizes are the episode's. ``progress``
    arguments are indices into ``points``, the resampled path; a walk starts at progress 0."""

    def __init__(self, episode: Episode, collider: Collider, stop_radius_m: float):
        self.collider = collider
        self.stop_radius_m = float(stop_radius_m)
        self.forward_step = episode.forward_step_m
        self.turn_deg = episode.turn_step_deg
        self.goal = np.asarray(episode.goal, dtype=np.float64)
        self.points, self.cost_after = resample_path(path_to_goal(episode), PATH_SPACING)
        self._memo: tuple[tuple, tuple[np.ndarray | None, int]] | None = None
        self.grid = NavGrid.for_scene(collider.scene, collider.body, collider.threads)

    def unreachable(self, start) -> str | None:
        """Where the body cannot follow the path from ``start`` (3,): the first leg between consecutive path
        points (the start first) that no walkable route joins (a step higher than ``max_climb_m``, a gap
        narrower than the body), as one line; None when every leg is walkable."""
        legs = np.vstack([np.asarray(start, dtype=np.float64)[None], self.points])
        joined = self.grid.connected(legs[:-1], legs[1:])
        if joined.all():
            return None
        k = int(np.argmin(joined))
        along = 0.0 if k == 0 else float(self.cost_after[0] - self.cost_after[k - 1])
        body = self.collider.body
        return (f"no walkable route from {_point(legs[k])} to {_point(legs[k + 1])}, {along:.2f} m along the "
                f"path, for a body of radius {body.radius_m:g} m climbing at most {body.max_climb_m:g} m")

    def act(self, pose: Pose, progress: int = 0) -> tuple[int, int]:
        """The expert's primitive action at ``pose`` (STOP=0 FORWARD=1 LEFT=2 RIGHT=3) and its progress after
        deciding, whichever action is then taken."""
        if np.linalg.norm(pose.position - self.goal) <= self.stop_radius_m:
            return STOP, progress
        target, progress = self.target(pose.position, progress)
        if target is None:
            return STOP, progress
        turns = self._turns_to_free_heading(pose, yaw_of_direction(target - pose.position))
        if turns is None:
            return STOP, progress
        return (FORWARD if turns == 0 else (LEFT if turns > 0 else RIGHT)), progress

    def step(self, pose: Pose, action: int) -> Pose:
        """The pose after ``action`` under the collider's motion."""
        return self.collider.step(pose, action, self.forward_step, self.turn_deg)

    def plan(self, pose: Pose, progress: int, max_actions: int) -> list[int]:
        """The oracle's own actions from ``pose`` with ``progress``: at most ``max_actions``, ending early with
        STOP."""
        actions: list[int] = []
        while len(actions) < max_actions:
            action, progress = self.act(pose, progress)
            actions.append(action)
            if action == STOP:
                break
            pose = self.step(pose, action)
        return actions

    def target(self, position, progress: int = 0) -> tuple[np.ndarray | None, int]:
        """(3,) the point the oracle heads for from ``position`` (3,), or None when it has no way on, and its
        progress after choosing it."""
        position = np.asarray(position, dtype=np.float64)
        if self._memo is None or self._memo[0] != (position.tobytes(), progress):
            chosen = self._choose_target(position, progress)
            # turning in place asks again with the new progress, which gives the same answer
            self._memo = ((position.tobytes(), chosen[1]), chosen)
        return self._memo[1]

    # ------------------------------------------------------------------ internals

    def _choose_target(self, position: np.ndarray, progress: int) -> tuple[np.ndarray | None, int]:
        passed = np.flatnonzero(np.linalg.norm(self.points[progress:] - position, axis=1) <= self.forward_step)
        progress += int(passed[-1]) if passed.size else 0
        index = np.arange(len(self.points))
        ahead = self._cheapest_reachable(position, index[progress:])
        if ahead is not None:
            return self.points[ahead], progress
        waypoint = self._grid_waypoint(position, progress)
        if waypoint is not None:
            return waypoint, progress
        behind = self._cheapest_reachable(position, index[:progress])
        return (None if behind is None else self.points[behind]), progress

    def _cheapest_reachable(self, position: np.ndarray, candidates: np.ndarray) -> int | None:
        """The index among ``candidates`` of the cheapest path point reachable in a straight line (ties: the
        farthest along the path), or None."""
        distance = np.linalg.norm(self.points[candidates] - position, axis=1)
        # a point at the agent's feet gives no direction; the goal is within stop_radius_m > this anyway
        keep = distance >= self.forward_step / 2
        candidates, cost = candidates[keep], np.round(distance[keep] + self.cost_after[candidates[keep]], 6)
        order = candidates[np.lexsort((-candidates, cost))]
        order = order[self.collider.line_of_sight(position, self.points[order])]
        # the first alone: it is usually reachable, and long lines are the costly part of a decision
        for batch in [order[:1]] + [order[i:i + SWEEP_BATCH] for i in range(1, len(order), SWEEP_BATCH)]:
            clear = self._reachable(position, self.points[batch])
            if clear.any():
                return int(batch[np.argmax(clear)])
        return None

    def _turns_to_free_heading(self, pose: Pose, desired: float) -> int | None:
        """Turn steps (+ left) to the reachable heading nearest ``desired`` whose forward step is free, else
        (wedged in by sliding) whose forward step slides at least half a step; None when there is none."""
        turn = math.radians(self.turn_deg)
        reach = math.ceil(180.0 / self.turn_deg)
        turns = np.arange(-reach, reach + 1)
        yaws = pose.yaw + turns * turn
        off = np.round(np.abs(wrap_angle(yaws - desired)), 9)
        order = np.lexsort((-turns, np.abs(turns), off))
        for batch in (order[:1], order[1:5], order[5:]):
            ends = pose.position + self.forward_step * np.stack([forward_vector(y) for y in yaws[batch]])
            ends[:, 1] = pose.position[1]
            free = self.collider.sweep(np.broadcast_to(pose.position, ends.shape), ends).clear
            if free.any():
                return int(turns[batch[np.argmax(free)]])
        moved = self.collider.forward(np.broadcast_to(pose.position, (len(order), 3)), yaws[order],
                                      self.forward_step) - pose.position
        far_enough = np.hypot(moved[:, 0], moved[:, 2]) >= self.forward_step / 2
        return int(turns[order[np.argmax(far_enough)]]) if far_enough.any() else None

    def _grid_waypoint(self, position: np.ndarray, progress: int) -> np.ndarray | None:
        """A waypoint toward the path ahead of ``progress`` over the scene's walkable cells (``NavGrid``, every
        floor level): the farthest point of the shortest route to a path point ahead that is reachable in a
        straight line. The route starts from the free cells next to the agent on its level that it reaches in
        a straight line. None when no route exists."""
        near = self.grid.cells_near(position, 2 * CELL_M)
        seeds = near[self._reachable(position, self.grid.cells[near])]
        route = self.grid.route(seeds, self.points[progress:])
        if route is None:
            return None
        return route[np.flatnonzero(self._reachable(position, route))[-1]]

    def _reachable(self, position: np.ndarray, points: np.ndarray) -> np.ndarray:
        """(N,) bool: the agent at ``position`` walks straight to each of ``points`` (N, 3) unblocked."""
        return self.collider.sweep(np.broadcast_to(position, points.shape), points,
                                   spacing=self.collider.body.radius_m, climb_run=self.forward_step).clear


def resample_path(waypoints: np.ndarray, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """Points (M, 3) along the polyline ``waypoints`` (W, 3) at most ``spacing`` metres apart (every waypoint
    kept), and (M,) the path length from each to the end."""
    segments = np.diff(waypoints, axis=0)
    lengths = np.linalg.norm(segments, axis=1)
    counts = np.maximum(np.ceil(lengths / spacing), 1).astype(int)
    pieces = [waypoints[i] + np.arange(n)[:, None] / n * segments[i] for i, n in enumerate(counts)]
    points = np.vstack(pieces + [waypoints[-1:]])
    cost_after = np.linalg.norm(np.diff(points, axis=0), axis=1)[::-1].cumsum()[::-1]
    return points, np.append(cost_after, 0.0)


def _point(point: np.ndarray) -> str:
    return "(" + ", ".join(f"{v:.2f}" for v in point) + ")"
