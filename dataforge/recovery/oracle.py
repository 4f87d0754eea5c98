"""The expert of an episode: from any pose, the primitive action toward the rest of the reference path, then
the goal, never through geometry.

The reference path (then the goal) is resampled every PATH_SPACING metres; each point has a cost to go: the
straight-line distance from the agent plus the path length left after it. The oracle keeps its progress
along the path: the index of the farthest point it has come within a forward step of. It heads for the
cheapest point from its progress on that it can reach in a straight line (the swept cylinder is clear and
the floor walkable, see ``Collider.sweep``); on the path that is the farthest point it sees ahead, so it cuts
corners as a shortest-path follower does. When no point ahead is reachable in a straight line it takes the
shortest route to one over a grid of free floor cells, and failing that heads back for the cheapest reachable
earlier point.

Toward its target it picks the heading (of those a whole number of turn steps away) nearest the direction of
the target whose forward step is free, and turns toward it one step at a time or goes forward. It stops within
``stop_radius_m`` of the goal, and stops early only when it has no way on. The action and the new progress are
a function of the pose and the progress alone.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from dataforge.actions import FORWARD, LEFT, RIGHT, STOP
from dataforge.geometry import Pose, forward_vector, wrap_angle, yaw_of_direction
from dataforge.recovery.motion import Collider
from dataforge.trajectories.episode import Episode
from dataforge.trajectories.follower import path_to_goal

PATH_SPACING = 0.25   # metres between resampled path points
SWEEP_BATCH = 4       # candidate points whose straight lines are swept at once
GRID_MARGIN = 3.0     # metres the fallback grid search extends beyond the path and the agent
GRID_CELL = 0.05      # metres between the cells of the fallback grid search


class FloorGrid(NamedTuple):
    """Cells on one floor level: ``centres`` (X, Z, 3) on the floor, ``free`` (X, Z) where the agent fits,
    ``graph`` (X*Z, X*Z) metres between neighbouring free cells (8-connected)."""

    centres: np.ndarray
    free: np.ndarray
    graph: csr_matrix

    def cells_of(self, points: np.ndarray) -> np.ndarray:
        """(N,) flat indices of the cells holding ``points`` (N, 3), -1 outside the grid."""
        low = self.centres[0, 0, [0, 2]]
        cell = np.round((points[:, [0, 2]] - low) / GRID_CELL).astype(np.int64)
        inside = np.all((cell >= 0) & (cell < self.free.shape), axis=1)
        return np.where(inside, cell[:, 0] * self.free.shape[1] + cell[:, 1], -1)

    def covers(self, position: np.ndarray) -> bool:
        """Whether ``position`` (3,) is at least half GRID_MARGIN inside the grid."""
        low, high = self.centres[0, 0, [0, 2]], self.centres[-1, -1, [0, 2]]
        return bool(np.all(position[[0, 2]] >= low + GRID_MARGIN / 2)
                    and np.all(position[[0, 2]] <= high - GRID_MARGIN / 2))


def floor_grid(collider: Collider, area: np.ndarray, height: float) -> FloorGrid:
    """The cells GRID_CELL apart over the floor points ``area`` (N, 2) (x, z) and GRID_MARGIN beyond, on the
    floor within ``max_climb`` of ``height``, free where the agent fits."""
    low = area.min(axis=0) - GRID_MARGIN
    shape = tuple(np.ceil((area.max(axis=0) + GRID_MARGIN - low) / GRID_CELL).astype(int) + 1)
    gx, gz = np.meshgrid(low[0] + GRID_CELL * np.arange(shape[0]), low[1] + GRID_CELL * np.arange(shape[1]),
                         indexing="ij")
    centres = np.stack([gx, np.full(shape, height), gz], axis=-1).reshape(-1, 3)
    floors = collider.floor_heights(centres)
    free = np.isfinite(floors)
    centres[free, 1] = floors[free]
    clearance, _ = collider.clearance(centres[free])
    free[np.flatnonzero(free)[clearance < collider.body.radius_m]] = False
    free = free.reshape(shape)
    return FloorGrid(centres.reshape(*shape, 3), free, _cell_graph(free))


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
        self._grids: dict[int, FloorGrid] = {}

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
        """A waypoint toward the path ahead of ``progress`` over the free cells of ``_floor_grid``: the
        farthest cell of the shortest grid route to a path point that is reachable in a straight line. The
        route starts from the free cells next to the agent that it reaches in a straight line. None when no
        route exists."""
        grid = self._floor_grid(position)
        centres = grid.centres.reshape(-1, 3)
        near = np.flatnonzero(grid.free.ravel() & (np.linalg.norm((centres - position)[:, [0, 2]], axis=1)
                                                   <= 2 * GRID_CELL))
        seeds = near[self._reachable(position, centres[near])]
        if seeds.size == 0:
            return None
        distance, predecessors, _ = dijkstra(grid.graph, directed=False, indices=seeds, min_only=True,
                                             return_predecessors=True)
        ends = grid.cells_of(self.points[progress:])
        ends = ends[ends >= 0]
        ends = ends[np.isfinite(distance[ends])]
        if ends.size == 0:
            return None
        route = [int(ends[np.argmin(distance[ends])])]
        while predecessors[route[-1]] >= 0:
            route.append(int(predecessors[route[-1]]))
        waypoints = centres[route[::-1]]
        return waypoints[np.flatnonzero(self._reachable(position, waypoints))[-1]]

    def _floor_grid(self, position: np.ndarray) -> FloorGrid:
        """The free floor cells over the path and the agent on the agent's floor level; made once per level,
        and again larger when the agent comes near its edge."""
        level = round(position[1] / self.collider.body.max_climb_m)
        grid = self._grids.get(level)
        if grid is None or not grid.covers(position):
            area = [self.points[:, [0, 2]], position[None, [0, 2]]]
            if grid is not None:
                area.append(grid.centres[[0, -1], [0, -1]][:, [0, 2]])
            self._grids[level] = grid = floor_grid(self.collider, np.vstack(area), position[1])
        return grid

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


def _cell_graph(free: np.ndarray) -> csr_matrix:
    """Sparse (X*Z, X*Z) metres between each pair of 8-connected neighbouring ``free`` (X, Z) cells."""
    size_x, size_z = free.shape
    index = np.arange(free.size).reshape(free.shape)
    rows, cols, lengths = [], [], []
    for dx, dz in ((1, 0), (0, 1), (1, 1), (1, -1)):
        a = index[:size_x - dx, max(0, -dz):size_z - max(0, dz)].ravel()
        b = a + dx * size_z + dz
        both = free.ravel()[a] & free.ravel()[b]
        rows.append(a[both])
        cols.append(b[both])
        lengths.append(np.full(int(both.sum()), GRID_CELL * math.hypot(dx, dz)))
    return csr_matrix((np.concatenate(lengths), (np.concatenate(rows), np.concatenate(cols))),
                      shape=(free.size, free.size))
