"""Small multi-level scenes for trying what changes level: two floors joined by stairs, or a step too high.

    scenes_root, episodes_dir, jsonl = write_floors("floors", "straight")
    # floors/scenes/floors/straight/straight.glb, floors/episodes/floors/floors.json.gz and floors_gt.json.gz,
    # floors/floors.jsonl (the same episodes as actions alone, no locations)

Kinds (``KINDS``): ``straight``, a two-floor house with a straight flight of 16 risers of 0.18 m and treads of
0.28 m; ``landing``, two flights of 8 risers of 0.19 m and treads of 0.25 m joined by a landing, a U-turn; and
``high_step``, one floor with a single 0.35 m step (too high for the default ``max_climb_m`` of 0.2). The house
is 8 x 4 m (x, z), Y up, the ground floor at y = 0, solid boxes with flat colours (a few hundred triangles).
Each kind has two episodes, up and down (for ``high_step``: onto the step and off it), whose reference path
goes through the middle of every tread; the ground truth (R2R-CE ``locations``) stands on the treads.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

from .episodes import GOAL_RADIUS, instruction_vocab, write_gzip_json
from .meshes import box_mesh, matte_material
from .routes import follow_waypoints

KINDS = ("straight", "landing", "high_step")
WIDTH_X, DEPTH_Z = 8.0, 4.0
SLAB = 0.1                    # floor, roof and wall thickness, metres
ROOM_HEIGHT_M = 2.6           # of the one-floor kind
COLOURS = {"ground floor": (150, 105, 60), "upper floor": (120, 140, 170), "steps": (220, 140, 50),
           "walls": (230, 220, 195), "roof": (245, 245, 240)}
Box = tuple[str, tuple[float, float, float], tuple[float, float, float]]


@dataclass(frozen=True)
class Floors:
    """A multi-level scene: ``boxes`` (part name, low corner, high corner), the ``routes`` of its episodes
    ((W, 3) floor points from the start to the goal, through every tread's middle), its ``riser_m`` and
    ``tread_m``, and ``storey_m``, the upper floor's height (the step's top for ``high_step``)."""

    kind: str
    boxes: tuple[Box, ...]
    routes: tuple[np.ndarray, ...]
    riser_m: float
    tread_m: float
    storey_m: float

    def floor_heights(self, points: np.ndarray, near: np.ndarray) -> np.ndarray:
        """(N,) the highest box top under each of ``points`` (N, 3) at most a riser above the heights
        ``near`` (N,) (a point's height along the route, less than a riser off the tread under it)."""
        tops = np.full((len(points), len(self.boxes)), -np.inf)
        for j, (_, lo, hi) in enumerate(self.boxes):
            inside = ((points[:, 0] >= lo[0]) & (points[:, 0] <= hi[0])
                      & (points[:, 2] >= lo[2]) & (points[:, 2] <= hi[2]))
            tops[inside, j] = hi[1]
        tops[tops > near[:, None] + self.riser_m + 1e-6] = -np.inf
        return tops.max(axis=1)


def make_floors(kind: str) -> Floors:
    """The scene of ``kind`` (one of KINDS)."""
    if kind == "straight":
        return _two_floors(kind, riser=0.18, tread=0.28, flights=(16,))
    if kind == "landing":
        return _two_floors(kind, riser=0.19, tread=0.25, flights=(8, 8))
    if kind == "high_step":
        return _high_step()
    raise ValueError(f"unknown kind {kind!r} (expected one of {', '.join(KINDS)})")


def floors_scene(floors: Floors) -> trimesh.Scene:
    """The trimesh scene of ``floors``: one part per colour."""
    scene = trimesh.Scene()
    for name, rgb in COLOURS.items():
        boxes = [box_mesh(lo, hi) for part, lo, hi in floors.boxes if part == name]
        if boxes:
            mesh = trimesh.util.concatenate(boxes)
            mesh.visual = trimesh.visual.TextureVisuals(material=matte_material(name, rgb))
            scene.add_geometry(mesh, geom_name=name, node_name=name)
    return scene


def write_floors(root, kind: str, forward_step_m: float = 0.25,
                 turn_deg: float = 15.0) -> tuple[Path, Path, Path]:
    """The scene of ``kind`` under ``root/scenes/floors/<kind>/<kind>.glb``, its episodes as R2R-CE split
    "floors" in ``root/episodes/`` (ground truth with locations), and the same episodes as actions alone in
    ``root/floors.jsonl``. Returns (scenes root, episodes directory, JSON Lines file)."""
    floors = make_floors(kind)
    root = Path(root)
    scene_id = f"floors/{kind}/{kind}.glb"
    glb = root / "scenes" / scene_id
    glb.parent.mkdir(parents=True, exist_ok=True)
    glb.write_bytes(floors_scene(floors).export(file_type="glb"))
    episodes, ground_truth, lines = [], {}, []
    for episode_id, route in enumerate(floors.routes, start=1):
        start_yaw = math.atan2(-(route[1] - route[0])[0], -(route[1] - route[0])[2])  # facing the first leg
        actions, locations = follow_waypoints(route[0], start_yaw, route[1:])
        locations[:, 1] = floors.floor_heights(locations, _heights_along(route, locations))
        instruction = f"Walk {'up' if route[-1][1] > route[0][1] else 'down'} the stairs and stop."
        rotation = [0.0, math.sin(start_yaw / 2), 0.0, math.cos(start_yaw / 2)]
        common = {"scene_id": scene_id, "start_position": route[0].tolist(), "start_rotation": rotation,
                  "goals": [{"position": route[-1].tolist(), "radius": GOAL_RADIUS}],
                  "reference_path": route.tolist()}
        episodes.append({"episode_id": episode_id, "trajectory_id": episode_id, **common,
                         "info": {"geodesic_distance": float(np.linalg.norm(np.diff(route, axis=0), axis=1).sum())},
                         "instruction": {"instruction_text": instruction, "instruction_tokens": []}})
        ground_truth[str(episode_id)] = {"locations": locations.tolist(), "actions": list(actions),
                                         "forward_steps": int(len(locations) - 1)}
        lines.append({"episode_id": f"{kind}-{episode_id}", **common, "instruction": instruction,
                      "actions": list(actions)})
    episodes_dir = root / "episodes"
    vocab = instruction_vocab([e["instruction"]["instruction_text"] for e in episodes])
    write_gzip_json(episodes_dir / "floors" / "floors.json.gz", {"episodes": episodes, "instruction_vocab": vocab})
    write_gzip_json(episodes_dir / "floors" / "floors_gt.json.gz", ground_truth)
    jsonl = root / "floors.jsonl"
    jsonl.write_text("".join(json.dumps(line) + "\n" for line in lines))
    return root / "scenes", episodes_dir, jsonl


def _two_floors(kind: str, riser: float, tread: float, flights: tuple[int, ...]) -> Floors:
    """Two floors joined by one straight flight along +x at z in [0, 1], or two flights of a U-turn (the
    first at z in [0, 1] along +x, a landing, the second at z in [1, 2] along -x)."""
    storey = riser * sum(flights)
    x0 = 1.5
    steps: list[Box] = []
    if len(flights) == 1:
        for k in range(1, flights[0]):
            steps.append(("steps", (x0 + (k - 1) * tread, 0.0, 0.0), (x0 + k * tread, k * riser, 1.0)))
        opening = (x0, x0 + (flights[0] - 1) * tread, 1.0)
        treads = [(x0 + (k - 0.5) * tread, k * riser, 0.5) for k in range(1, flights[0])]
        up = [(0.5, 0.0, 0.5), (x0 - 0.3, 0.0, 0.5), *treads, (opening[1] + 0.3, storey, 0.5), (7.0, storey, 3.0)]
    else:
        first, _ = flights
        landing_x = x0 + (first - 1) * tread
        for k in range(1, first):
            steps.append(("steps", (x0 + (k - 1) * tread, 0.0, 0.0), (x0 + k * tread, k * riser, 1.0)))
        steps.append(("steps", (landing_x, 0.0, 0.0), (landing_x + 1.2, first * riser, 2.0)))
        for k in range(first + 1, sum(flights)):
            right = landing_x - (k - first - 1) * tread
            steps.append(("steps", (right - tread, 0.0, 1.0), (right, k * riser, 2.0)))
        opening = (x0, landing_x + 1.2, 2.0)
        treads_up = [(x0 + (k - 0.5) * tread, k * riser, 0.5) for k in range(1, first)]
        treads_back = [(landing_x - (k - first - 0.5) * tread, k * riser, 1.5) for k in range(first + 1, sum(flights))]
        up = [(0.5, 0.0, 0.5), (x0 - 0.3, 0.0, 0.5), *treads_up, (landing_x + 0.6, first * riser, 0.5),
              (landing_x + 0.6, first * riser, 1.5), *treads_back, (x0 - 0.3, storey, 1.5), (1.0, storey, 3.2)]
    ox0, ox1, oz1 = opening
    upper = [((0.0, 0.0 + oz1), (WIDTH_X, DEPTH_Z)), ((0.0, 0.0), (ox0, oz1)), ((ox1, 0.0), (WIDTH_X, oz1))]
    boxes = [("ground floor", (0.0, -SLAB, 0.0), (WIDTH_X, 0.0, DEPTH_Z)), *steps]
    boxes += [("upper floor", (lo[0], storey - SLAB, lo[1]), (hi[0], storey, hi[1])) for lo, hi in upper]
    boxes += _shell(2 * storey)
    route = np.array(up, dtype=np.float64)
    return Floors(kind, tuple(boxes), (route, route[::-1].copy()), riser, tread, storey)


def _high_step() -> Floors:
    """One floor with a 0.35 m platform over x in [4, 8]."""
    step = 0.35
    boxes = [("ground floor", (0.0, -SLAB, 0.0), (WIDTH_X, 0.0, DEPTH_Z)),
             ("steps", (4.0, 0.0, 0.0), (WIDTH_X, step, DEPTH_Z)), *_shell(ROOM_HEIGHT_M)]
    route = np.array([(1.0, 0.0, 2.0), (3.8, 0.0, 2.0), (4.3, step, 2.0), (6.5, step, 2.0)])
    return Floors("high_step", tuple(boxes), (route, route[::-1].copy()), step, 0.0, step)


def _shell(height: float) -> list[Box]:
    """The outer walls around the 8 x 4 m footprint and the roof at ``height``."""
    walls = [((-SLAB, 0.0), (0.0, DEPTH_Z)), ((WIDTH_X, 0.0), (WIDTH_X + SLAB, DEPTH_Z)),
             ((-SLAB, -SLAB), (WIDTH_X + SLAB, 0.0)), ((-SLAB, DEPTH_Z), (WIDTH_X + SLAB, DEPTH_Z + SLAB))]
    boxes: list[Box] = [("walls", (lo[0], -SLAB, lo[1]), (hi[0], height, hi[1])) for lo, hi in walls]
    return boxes + [("roof", (0.0, height, 0.0), (WIDTH_X, height + SLAB, DEPTH_Z))]


def _heights_along(route: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(N,) the height of the polyline ``route`` (W, 3) at the nearest point to each of ``points`` (N, 3),
    horizontally."""
    a, b = route[:-1], route[1:]
    ab = (b - a)[:, [0, 2]]
    ap = points[:, None, [0, 2]] - a[None, :, [0, 2]]
    s = np.clip(np.einsum("nsk,sk->ns", ap, ab) / np.maximum(np.einsum("sk,sk->s", ab, ab), 1e-12), 0.0, 1.0)
    nearest = a[None, :, [0, 2]] + s[..., None] * ab[None]
    segment = np.linalg.norm(points[:, None, [0, 2]] - nearest, axis=2).argmin(axis=1)
    rows = np.arange(len(points))
    return a[segment, 1] + s[rows, segment] * (b - a)[segment, 1]
