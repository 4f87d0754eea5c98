"""Trajectories from anywhere (DAgger rollouts, custom paths) as JSON Lines: one episode per line.

The format is documented in docs/jsonl_format.md. A line gives per-step ``poses`` and/or primitive
``actions``: actions are inferred from poses alone; a build walks actions alone over the scene's floor (the
worker's ``on_the_floor``), a replay without a scene dead-reckons them.
"""
from __future__ import annotations

import gzip
import itertools
import zlib
from collections.abc import Iterator
from pathlib import Path

from dataforge.errors import InputError
from dataforge.geometry import Pose
from dataforge.recipe import DEFAULT_SIZE_CAPS, SizeCaps
from dataforge.trajectories.episode import Episode
from dataforge.trajectories.fields import (FieldError, InvalidHandler, ReadReporter, as_actions, as_goals, as_id,
                                           check_length,
                                           as_point, as_instruction, as_points, as_text, as_yaw, check_step_sizes,
                                           decode_json, disk_file, episode_fields, episode_label, record_id, required,
                                           type_name)
from dataforge.trajectories.replay import infer_actions

DEFAULT_GOAL_RADIUS = 3.0
DEFAULT_SOURCE = "jsonl"
REPORT_LINES = 256  # between two reports of the position in the file (a tell() each)


def read_jsonl(path, split: str | None = None, forward_step: float = 0.25, turn_deg: float = 15.0,
               tilt_deg: float | None = None, on_invalid: InvalidHandler | None = None,
               size_caps: SizeCaps = DEFAULT_SIZE_CAPS, on_read: ReadReporter | None = None) -> Iterator[Episode]:
    """Stream the episodes of a ``.jsonl`` (or ``.jsonl.gz``) file, one per non-blank line.

    ``split`` is used for lines without one (default: the file name up to its first dot);
    ``forward_step`` (metres), ``turn_deg`` and ``tilt_deg`` (degrees per LOOK_UP / LOOK_DOWN; None refuses
    them) are the action space of the trajectories.
    ``on_invalid(error)``, when given, receives the InputError of a malformed line, which is then left out.
    ``size_caps``: a line over ``episode_bytes`` or a file over ``file_bytes`` (inflated, counted as it is read)
    is refused as soon as that much is read; an instruction over ``instruction_chars`` is a malformed line.
    ``on_read(path, bytes_read, file_bytes)``, when given, is told every so often how far into the file the
    reading is (progress).
    """
    check_step_sizes(forward_step, turn_deg, tilt_deg)
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "", "file not found")
    return jsonl_episodes(path, split or path.name.split(".")[0], forward_step, turn_deg, tilt_deg, on_invalid,
                          size_caps, on_read)


def jsonl_episodes(path: Path, split: str, forward_step: float, turn_deg: float, tilt_deg: float | None = None,
                   on_invalid: InvalidHandler | None = None, caps: SizeCaps = DEFAULT_SIZE_CAPS,
                   on_read: ReadReporter | None = None) -> Iterator[Episode]:
    seen: set[str] = set()
    for number, line in numbered_lines(path, caps, on_read):
        if not line.strip():
            continue
        try:
            record = decode_json(line, path, f"line {number}")
            with episode_fields(path, episode_label(f"line {number}", record), record_id(record)):
                episode = line_episode(record, split, forward_step, turn_deg, tilt_deg, caps.instruction_chars,
                                       caps.episode_actions)
                if episode.episode_id in seen:
                    raise FieldError("episode_id", "duplicate episode id")
        except InputError as err:
            if on_invalid is None:
                raise
            on_invalid(err)
            continue
        seen.add(episode.episode_id)
        yield episode


def numbered_lines(path: Path, caps: SizeCaps = DEFAULT_SIZE_CAPS,
                   on_read: ReadReporter | None = None) -> Iterator[tuple[int, bytes]]:
    """(1-based line number, raw line) of a plain or gzipped file, read lazily: at most ``caps.episode_bytes``
    of a line and ``caps.file_bytes`` of the (inflated) file are read before it is refused; ``on_read`` is
    told how far into the file the reading is every ``REPORT_LINES`` lines."""
    opener = gzip.open if path.suffix == ".gz" else open
    number, read_bytes = 1, 0
    try:
        with opener(path, "rb") as f:
            file, file_bytes = disk_file(f)
            for number in itertools.count(1):
                line = f.readline(caps.episode_bytes + 1)
                if on_read is not None and (not line or number % REPORT_LINES == 0):
                    on_read(path, file.tell(), file_bytes)
                if not line:
                    return
                read_bytes += len(line)
                if len(line) > caps.episode_bytes:
                    raise InputError(path, f"line {number}", f"over {caps.episode_bytes} bytes, the cap on one "
                                     "episode (inputs.max_episode_bytes); raise it to read this file")
                if read_bytes > caps.file_bytes:
                    raise InputError(path, "", f"inflates to over {caps.file_bytes} bytes, the cap on one episode "
                                               "file (inputs.max_episode_file_bytes); raise it to read this file")
                yield number, line
    except (OSError, EOFError, zlib.error) as err:
        raise InputError(path, f"line {number}", f"cannot read: {err or type(err).__name__}") from None


def line_episode(record, split: str, forward_step: float, turn_deg: float, tilt_deg: float | None = None,
                 max_instruction_chars: int = DEFAULT_SIZE_CAPS.instruction_chars,
                 max_actions: int = DEFAULT_SIZE_CAPS.episode_actions) -> Episode:
    """The Episode of one parsed line (at most ``max_actions`` actions or poses); FieldError for a bad field."""
    episode_id = as_id(required(record, "episode_id"), "episode_id")
    poses = as_poses(record["poses"], "poses", max_actions) if record.get("poses") is not None else None
    actions = as_actions(record["actions"], "actions", max_actions) if record.get("actions") is not None else None
    if poses is None and actions is None:
        raise FieldError("actions", "missing: give per-step poses and/or primitive actions")
    if poses is not None and actions is None:
        actions = infer_actions(poses, forward_step, turn_deg)
    if "start_position" in record or poses is None:
        start = Pose(as_point(required(record, "start_position"), "start_position"),
                     as_yaw(required(record, "start_rotation"), "start_rotation"))
    else:
        start = poses[0]
    goals, radius = as_goals(record.get("goals") or [], "goals")
    extra = record.get("extra", {})
    if not isinstance(extra, dict):
        raise FieldError("extra", f"expected an object, got {type_name(extra)}")
    return Episode(
        episode_id=episode_id,
        trajectory_id=as_id(record.get("trajectory_id", episode_id), "trajectory_id"),
        scene_id=as_text(required(record, "scene_id"), "scene_id"),
        split=as_text(record.get("split", split), "split"),
        instruction=as_instruction(required(record, "instruction"), "instruction", max_instruction_chars),
        start=start,
        goals=goals,
        goal_radius=DEFAULT_GOAL_RADIUS if radius is None else radius,
        reference_path=as_points(record.get("reference_path") or [], "reference_path"),
        actions=actions,
        poses=poses,
        forward_step_m=forward_step,
        turn_step_deg=turn_deg,
        tilt_step_deg=tilt_deg,
        source=as_text(record.get("source", DEFAULT_SOURCE), "source"),
        extra=extra,
    )


def as_poses(value, field: str, max_poses: int | None = None) -> tuple[Pose, ...]:
    """Poses from a non-empty list of {"position": [x, y, z], "rotation": [x, y, z, w]}, at most ``max_poses``."""
    if not isinstance(value, list) or not value:
        raise FieldError(field, f"expected a non-empty list of {{position, rotation}}, got {type_name(value)}")
    check_length(value, field, max_poses, "poses")
    return tuple(Pose(as_point(required(pose, "position", f"{field}[{i}]"), f"{field}[{i}].position"),
                      as_yaw(required(pose, "rotation", f"{field}[{i}]"), f"{field}[{i}].rotation"))
                 for i, pose in enumerate(value))
