"""R2R-style instructions in words for a walked route, naming its rooms, turns and landmarks.

"Leave the bedroom through the door on your left. Walk through the living room past the green sofa and turn
right through the next doorway. Stop next to the red table in the kitchen."
"""
from __future__ import annotations

import math

import numpy as np

from ..geometry import wrap_angle, yaw_of_direction
from .layout import House, rect_distances
from .routes import Route

PASSING_DISTANCE = 1.5   # a landmark this close to the walked path counts as passed
LEAVE_VERBS = ("Leave", "Exit", "Walk out of")
CROSS_VERBS = ("Walk through", "Go through", "Cross")
STOP_VERBS = ("Stop next to", "Wait next to", "Stop beside")
DOOR_PHRASES = {"ahead": "in front of you", "left": "on your left", "right": "on your right",
                "behind": "behind you"}
TURN_PHRASES = {"ahead": "continue straight", "left": "turn left", "right": "turn right",
                "behind": "turn around"}


def describe_route(house: House, route: Route, rng: np.random.Generator) -> str:
    """The instruction for ``route``; ``rng`` picks among synonymous verbs."""
    rooms, doors = route.rooms, route.doors
    first_door = _relative_direction(route.start_yaw, doors[0].centre - route.start[[0, 2]])
    leave = f"{_pick(rng, LEAVE_VERBS)} the {house.rooms[rooms[0]].name} through the door " \
            f"{DOOR_PHRASES[first_door]}"
    goal = f"{_pick(rng, STOP_VERBS).lower()} the {route.goal.name} in the {house.rooms[route.goal.room].name}"
    if len(doors) == 1:
        return f"{leave} and {goal}."
    sentences = [leave + "."]
    for i in range(1, len(doors)):
        before, after = doors[i - 1].crossing(rooms[i - 1])   # walking into rooms[i]
        heading = yaw_of_direction(_to_3d(after - before))
        turn = TURN_PHRASES[_relative_direction(heading, doors[i].centre - after)]
        landmark = _passed_landmark(house, route, rooms[i])
        past = f" past the {landmark}" if landmark else ""
        sentences.append(f"{_pick(rng, CROSS_VERBS)} the {house.rooms[rooms[i]].name}{past} and {turn} through the "
                         f"next doorway.")
    sentences.append(goal[0].upper() + goal[1:] + ".")
    return " ".join(sentences)


def _relative_direction(yaw: float, direction_xz) -> str:
    """Which quarter around an agent facing ``yaw`` the floor direction (2,) (x, z) lies in: ahead, left,
    right or behind."""
    angle = wrap_angle(yaw_of_direction(_to_3d(direction_xz)) - yaw)  # positive is to the left
    if abs(angle) <= math.pi / 4:
        return "ahead"
    if abs(angle) >= 3 * math.pi / 4:
        return "behind"
    return "left" if angle > 0 else "right"


def _passed_landmark(house: House, route: Route, room: int) -> str | None:
    """Name of the furniture in ``room`` passed closest where the route walks there, preferring the
    distinctly coloured pieces over plants and lamps; None when nothing is within PASSING_DISTANCE."""
    walked = route.locations[:, [0, 2]]
    walked = walked[[house.room_of(p) == room for p in walked]]
    items = [item for item in house.furniture if item.room == room]
    if not len(walked) or not items:
        return None
    distances = rect_distances(walked, np.array([item.footprint.as_array() for item in items])).min(axis=0)
    passed = [(item.kind.vertex_coloured, distance, item.name)
              for item, distance in zip(items, distances) if distance <= PASSING_DISTANCE]
    return min(passed)[2] if passed else None


def _to_3d(xz) -> np.ndarray:
    return np.array([xz[0], 0.0, xz[1]])


def _pick(rng: np.random.Generator, options: tuple[str, ...]) -> str:
    return options[int(rng.integers(len(options)))]
