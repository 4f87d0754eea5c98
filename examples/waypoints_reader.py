"""A custom trajectory reader: episodes from a CSV of waypoints, for a recipe's ``inputs.format``.

Many labs keep paths as waypoints exported from a planner rather than as simulator actions. This reader turns
each CSV row into an ``Episode`` and lets dataforge's follower produce the primitive actions along the path:

    episode_id,split,scene_id,instruction,waypoints
    kitchen-1,train,demo/house_0/house_0.glb,"Walk into the kitchen.","1.0 0.1 2.0; 1.0 0.1 0.5; 2.5 0.1 0.5"

Waypoints are ``x y z`` points in the Habitat frame (metres, Y up) separated by ``;``; the agent starts at
the first one facing the second. ``split`` may be left empty (the reader's ``split`` option is used then).
Use it from a recipe with this folder on the Python path (``PYTHONPATH=examples dataforge build ...``):

    inputs:
      format: "waypoints_reader:read_waypoints"
      path: paths.csv
      scenes_root: ../data/scene_datasets
"""
from __future__ import annotations

import csv
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from dataforge.errors import InputError
from dataforge.geometry import Pose, yaw_of_direction
from dataforge.trajectories import Episode, follow_reference_path

COLUMNS = ("episode_id", "split", "scene_id", "instruction", "waypoints")


def read_waypoints(path, split: str = "train", forward_step: float = 0.25,
                   turn_deg: float = 15.0) -> Iterator[Episode]:
    """Stream one Episode per row of the CSV file ``path``, its actions made by the follower (source
    "follower"); ``forward_step`` (metres) and ``turn_deg`` are the follower's action space. A bad row
    raises InputError naming the file, the line and the column."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "", "file not found")
    return _episodes(path, split, forward_step, turn_deg)


def _episodes(path: Path, split: str, forward_step: float, turn_deg: float) -> Iterator[Episode]:
    with open(path, newline="", encoding="utf-8") as f:
        rows = csv.DictReader(f)
        missing = [c for c in COLUMNS if c not in (rows.fieldnames or [])]
        if missing:
            raise InputError(path, "header", f"missing column(s) {', '.join(missing)}; expected {', '.join(COLUMNS)}")
        for line, row in enumerate(rows, start=2):
            where = f"line {line} (episode_id={row['episode_id']})"
            waypoints = _points(row["waypoints"], path, f"{where}.waypoints")
            episode = Episode(episode_id=row["episode_id"], trajectory_id=row["episode_id"],
                              scene_id=row["scene_id"], split=row["split"] or split,
                              instruction=row["instruction"],
                              start=Pose(waypoints[0], yaw_of_direction(waypoints[1] - waypoints[0])),
                              goals=waypoints[-1:], reference_path=waypoints)
            yield follow_reference_path(episode, forward_step=forward_step, turn_deg=turn_deg)


def _points(text: str, path: Path, field: str) -> np.ndarray:
    """(N >= 2, 3) float64 waypoints from ``"x y z; x y z; ..."``."""
    try:
        points = np.array([[float(v) for v in p.split()] for p in text.split(";") if p.strip()], dtype=np.float64)
    except ValueError:
        raise InputError(path, field, f"expected 'x y z; x y z; ...' numbers, got {text!r}") from None
    if points.ndim != 2 or points.shape[1] != 3 or len(points) < 2 or not np.isfinite(points).all():
        raise InputError(path, field, f"expected at least two finite 'x y z' points, got {text!r}")
    if np.linalg.norm((points[1] - points[0])[[0, 2]]) == 0.0:
        raise InputError(path, field, "the first two waypoints share x and z, so there is no start heading")
    return points
