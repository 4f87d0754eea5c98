"""Collision-free routes through the demo house, discretised into VLN-CE primitive actions.

A route runs from near a room centre through the doorways of the shortest chain of rooms (doorway waypoints
sit ``DOOR_APPROACH`` in front of and behind each doorway, intermediate room centres are skipped where the
straight line is clear) to a spot in front of a landmark. The agent follows it like VLN-CE's reference
follower: turn 15 degrees at a time toward the next waypoint, step 0.25 m, switch waypoint within one step.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.sparse.csgraph import shortest_path

from ..actions import FORWARD, LEFT, RIGHT, STOP
from ..geometry import forward_vector, wrap_angle, yaw_of_direction
from .layout import Door, Furniture, House, segment_points

FORWARD_STEP = 0.25
TURN_ANGLE = math.radians(15.0)
START_JITTER = 0.3        # metres around the room centre
LEG_CLEARANCE = 0.45      # straight lines between waypoints keep this far from walls and furniture
STEP_CLEARANCE = 0.3      # every recorded position does (0.25 m promised, plus a margin)
MAX_ACTIONS = 2000


@dataclass(frozen=True)
class Route:
    """A planned and walked route: ``rooms`` visited, ``doors`` crossed (in order), ``waypoints`` (M, 3)
    after the start and ending at the goal, and the walk: ``actions`` and ``locations`` (F + 1, 3), the
    start then the position after every FORWARD."""

    rooms: tuple[int, ...]
    doors: tuple[Door, ...]
    goal: Furniture
    start: np.ndarray
    start_yaw: float
    waypoints: np.ndarray
    actions: tuple[int, ...]
    locations: np.ndarray

    @property
    def reference_path(self) -> np.ndarray:
        """(M + 1, 3) the start and the waypoints."""
        return np.vstack([self.start, self.waypoints])

    @property
    def length(self) -> float:
        """Metres along the reference path."""
        return float(np.linalg.norm(np.diff(self.reference_path, axis=0), axis=1).sum())


def follow_waypoints(start, start_yaw: float, waypoints) -> tuple[list[int], np.ndarray]:
    """Actions and locations (F + 1, 3) of an agent at ``start`` (3,) facing ``start_yaw`` that visits
    ``waypoints`` (M, 3) in turn and stops within one forward step of the last."""
    position = np.asarray(start, dtype=np.float64)
    turns = 0
    actions, locations = [], [position]
    for target in np.asarray(waypoints, dtype=np.float64):
        while np.linalg.norm((target - position)[[0, 2]]) > FORWARD_STEP:
            if len(actions) > MAX_ACTIONS:
                raise RuntimeError(f"no progress toward waypoint {target.tolist()}")
            error = wrap_angle(yaw_of_direction(target - position) - (start_yaw + turns * TURN_ANGLE))
            while abs(error) > TURN_ANGLE / 2:
                step = 1 if error > 0 else -1   # a left turn is +yaw
                actions.append(LEFT if step > 0 else RIGHT)
                turns += step
                error -= step * TURN_ANGLE
            position = position + FORWARD_STEP * forward_vector(wrap_angle(start_yaw + turns * TURN_ANGLE))
            actions.append(FORWARD)
            locations.append(position)
    actions.append(STOP)
    return actions, np.array(locations)


def sample_routes(house: House, count: int) -> list[Route]:
    """``count`` routes between different rooms of ``house``, each to a flat-coloured landmark; the same
    house gives the same routes, and a larger ``count`` only appends to them."""
    rng = np.random.default_rng([house.seed, 1])
    goals = [item for item in house.furniture if not item.kind.vertex_coloured]
    routes: list[Route] = []
    for _ in range(100 * count):
        if len(routes) == count:
            return routes
        route = _try_route(house, rng, goals)
        if route is not None:
            routes.append(route)
    raise RuntimeError(f"found only {len(routes)} of {count} collision-free routes in house {house.seed}")


def _try_route(house: House, rng, goals: list[Furniture]) -> Route | None:
    """A random route, or None when it would come too close to a wall or furniture."""
    goal = goals[rng.integers(len(goals))]
    start_room = int(rng.integers(len(house.rooms)))
    if start_room == goal.room:
        return None
    start = _floor_point(house.rooms[start_room].centre + rng.uniform(-START_JITTER, START_JITTER, 2))
    start_yaw = float(rng.uniform(-math.pi, math.pi))
    rooms = _room_chain(house, start_room, goal.room)
    doors = tuple(_door_between(house, a, b) for a, b in zip(rooms[:-1], rooms[1:]))
    waypoints = _shortcut(house, start, _waypoints(house, rooms, doors, goal))
    legs = np.vstack([start, waypoints])[:, [0, 2]]
    if any(house.clearance(segment_points(a, b)).min() < LEG_CLEARANCE for a, b in zip(legs[:-1], legs[1:])):
        return None
    actions, locations = follow_waypoints(start, start_yaw, waypoints)
    floor = locations[:, [0, 2]]
    if house.clearance(floor).min() < STEP_CLEARANCE or min(house.room_of(p) for p in floor) < 0:
        return None
    return Route(rooms, doors, goal, start, start_yaw, waypoints, tuple(actions), locations)


def _room_chain(house: House, start: int, goal: int) -> tuple[int, ...]:
    """Rooms on the shortest walk centre -> doorway -> centre from ``start`` to ``goal``."""
    weights = np.zeros((len(house.rooms), len(house.rooms)))
    for door in house.doors:
        a, b = door.rooms
        weights[a, b] = weights[b, a] = (np.linalg.norm(house.rooms[a].centre - door.centre)
                                         + np.linalg.norm(house.rooms[b].centre - door.centre))
    _, predecessors = shortest_path(weights, directed=False, return_predecessors=True, indices=start)
    chain = [goal]
    while chain[-1] != start:
        chain.append(int(predecessors[chain[-1]]))
    return tuple(chain[::-1])


def _door_between(house: House, a: int, b: int) -> Door:
    return next(door for door in house.doors if set(door.rooms) == {a, b})


def _waypoints(house: House, rooms, doors, goal: Furniture) -> list[tuple[np.ndarray, bool]]:
    """Door crossings and the centres of the rooms after them, then the goal: floor points (3,), each with
    whether a straight line may skip it (room centres only)."""
    points = []
    for room, door in zip(rooms, doors):
        points += [(_floor_point(p), False) for p in door.crossing(room)]
        points.append((_floor_point(house.rooms[door.other(room)].centre), True))
    return points + [(_floor_point(goal.goal), False)]


def _shortcut(house: House, start, waypoints: list[tuple[np.ndarray, bool]]) -> np.ndarray:
    """(M, 3) the waypoints without the skippable ones a clear straight line can cut out."""
    kept = [start]
    for (point, skippable), (following, _) in zip(waypoints[:-1], waypoints[1:]):
        line = segment_points(kept[-1][[0, 2]], following[[0, 2]])
        if not (skippable and house.clearance(line).min() >= LEG_CLEARANCE):
            kept.append(point)
    return np.array(kept[1:] + [waypoints[-1][0]])


def _floor_point(xz) -> np.ndarray:
    """(3,) the floor point (y = 0) at (x, z)."""
    return np.array([xz[0], 0.0, xz[1]], dtype=np.float64)
