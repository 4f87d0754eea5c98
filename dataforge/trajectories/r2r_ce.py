"""R2R-CE episodes (VLN-CE ``{split}.json.gz``) with their ground truth (``{split}_gt.json.gz``).

The episode file is ``{"episodes": [...], "instruction_vocab": ...}``; the ground truth maps
``str(episode_id)`` to ``{"actions", "locations", "forward_steps"}``. RxR-CE shares this layout, so its
reader reuses :func:`vlnce_episodes` with its own instruction fields.

R2R-CE's action space (VLN-CE ``habitat_extensions/config/vlnce_task.yaml``: ``POSSIBLE_ACTIONS: [STOP,
MOVE_FORWARD, TURN_LEFT, TURN_RIGHT]``) has no looks, so an action 4 or 5 in its ground truth is refused.
"""
from __future__ import annotations

import functools
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path

from dataforge.actions import FORWARD
from dataforge.errors import InputError
from dataforge.geometry import Pose
from dataforge.recipe import DEFAULT_SIZE_CAPS, SizeCaps
from dataforge.trajectories.episode import Episode
from dataforge.trajectories.fields import (FieldError, InvalidHandler, ReadReporter, as_actions, as_goals, as_id,
                                           as_point, as_instruction, as_points, as_text, as_timed_words, as_tokens,
                                           as_yaw, check_step_sizes, episode_fields, episode_label, is_number,
                                           record_id, required)
from dataforge.trajectories.jsonstream import array_items
from dataforge.trajectories.split_index import SplitIndex

DEFAULT_GOAL_RADIUS = 3.0
InstructionParser = Callable[[object], tuple[str, dict]]
# Instruction fields that are large (a list per instruction), so readers convert them only when asked.
OPTIONAL_INSTRUCTION_FIELDS = {"instruction_tokens": as_tokens, "timed_instruction": as_timed_words}
R2R_OPTIONAL_FIELDS = ("instruction_tokens",)


def read_r2r_ce(path, split: str | None = None, forward_step: float = 0.25, turn_deg: float = 15.0,
                instruction_fields: Iterable[str] = (), on_invalid: InvalidHandler | None = None,
                size_caps: SizeCaps = DEFAULT_SIZE_CAPS, on_ground_truth: Callable[[int], None] | None = None,
                on_read: ReadReporter | None = None) -> Iterator[Episode]:
    """Stream the episodes of an R2R-CE split.

    ``path`` is the split's ``.json.gz`` file, or a directory holding ``{split}/{split}.json.gz`` or
    ``{split}.json.gz`` (``split`` defaults to the file's or the directory's name). The ground truth
    ``{split}_gt.json.gz`` beside it is loaded when present; episodes missing from it have no actions.
    ``instruction_fields``: optional instruction fields to keep in ``extra`` (``instruction_tokens``).
    ``on_invalid(error)``, ``size_caps``, ``on_ground_truth(entries)``, ``on_read``: see :func:`vlnce_episodes`.
    """
    check_step_sizes(forward_step, turn_deg)
    keep = optional_fields(instruction_fields, R2R_OPTIONAL_FIELDS)
    episodes_file, split = locate_split_file(path, split, "")
    parse = functools.partial(r2r_instruction, keep=keep, max_chars=size_caps.instruction_chars)
    return vlnce_episodes(episodes_file, split, parse, action_space(forward_step, turn_deg), on_invalid=on_invalid,
                          caps=size_caps, on_ground_truth=on_ground_truth, on_read=on_read)


def r2r_instruction(value, keep: tuple[str, ...] = (),
                    max_chars: int = DEFAULT_SIZE_CAPS.instruction_chars) -> tuple[str, dict]:
    text = as_instruction(required(value, "instruction_text", "instruction"), "instruction.instruction_text",
                          max_chars)
    return text, optional_instruction_fields(value, keep)


def optional_fields(names: Iterable[str], offered: tuple[str, ...]) -> tuple[str, ...]:
    """``names`` as a tuple; InputError (field ``instruction_fields``) unless each is one of ``offered``."""
    names = (names,) if isinstance(names, str) else tuple(names)
    unknown = [name for name in names if name not in offered]
    if unknown:
        raise InputError("", "instruction_fields", f"unknown {unknown}; this reader keeps some of {list(offered)}")
    return names


def optional_instruction_fields(value: dict, keep: tuple[str, ...], parsers=OPTIONAL_INSTRUCTION_FIELDS) -> dict:
    """The ``keep`` optional fields of an ``instruction`` object, converted by ``parsers`` (name -> parse);
    absent or null ones are left out."""
    return {name: parsers[name](value[name], f"instruction.{name}")
            for name in keep if value.get(name) is not None}


def action_space(forward_step: float, turn_deg: float, tilt_deg: float | None = None) -> dict:
    """The Episode keyword arguments of a reader's primitive action space."""
    return {"forward_step_m": forward_step, "turn_step_deg": turn_deg, "tilt_step_deg": tilt_deg}


def locate_split_file(path, split: str | None, suffix: str) -> tuple[Path, str]:
    """The ``{split}{suffix}.json.gz`` file that ``path`` names or holds, and the split's name."""
    path = Path(path)
    if path.is_dir():
        split = split or path.name
        name = f"{split}{suffix}.json.gz"
        candidates = [path / split / name, path / name]
        found = next((c for c in candidates if c.is_file()), None)
        if found is None:
            raise InputError(path, "", f"no {name} in it or in its {split}/ folder")
        return found, split
    if not path.is_file():
        raise InputError(path, "", "file not found")
    stem = path.name.split(".")[0]
    return path, split or (stem[:-len(suffix)] if suffix and stem.endswith(suffix) else stem)


def gt_file_of(episodes_file: Path) -> Path:
    """``val_seen.json.gz`` -> ``val_seen_gt.json.gz`` beside it."""
    stem, _, extension = episodes_file.name.partition(".")
    return episodes_file.with_name(f"{stem}_gt.{extension}")


def vlnce_episodes(episodes_file: Path, split: str, parse_instruction: InstructionParser, space: dict,
                   keep: Callable[[dict], bool] | None = None, extra: dict | None = None,
                   on_invalid: InvalidHandler | None = None, index: SplitIndex | None = None,
                   caps: SizeCaps = DEFAULT_SIZE_CAPS, on_ground_truth: Callable[[int], None] | None = None,
                   on_read: ReadReporter | None = None) -> Iterator[Episode]:
    """Episodes of a VLN-CE style file (and its ground truth when present), one at a time.

    ``parse_instruction`` turns the ``instruction`` object into (text, extra); ``space`` is the action space
    (:func:`action_space`); ``keep(extra)`` filters episodes before their ground truth is converted;
    ``extra`` is added to every episode's extra. ``index``: a ``SplitIndex`` shared with the files read
    before this one (another RxR role's), to refuse an id one of them already gave; its owner closes it (None:
    one of this file's own). ``on_invalid(error)``, when given, receives the InputError of a malformed episode,
    which is then left out (file-level problems always raise, an episode or a file over ``caps`` among them:
    see ``jsonstream``). ``on_ground_truth(entries)``, when given, is told every so often how many more
    ground-truth entries were indexed (before the first episode; progress). ``on_read(path, bytes_read,
    file_bytes)``, when given, is told after each chunk how far into the episode file the reading is (progress).
    """
    gt_file = gt_file_of(episodes_file)
    gt = gt_file if gt_file.is_file() else None
    own_index = index is None
    if own_index:
        index = SplitIndex(gt, caps, on_ground_truth)
    else:
        index.load_ground_truth(gt, on_ground_truth)
    try:
        for i, record in enumerate(episode_records(episodes_file, caps, on_read)):
            try:
                episode = _vlnce_episode(record, f"episodes[{i}]", index, episodes_file, split, parse_instruction,
                                         space, keep, extra, gt_file)
            except InputError as err:
                if on_invalid is None:
                    raise
                on_invalid(err)
                continue
            if episode is not None:
                yield episode
    finally:
        if own_index:
            index.close()


def _vlnce_episode(record, index_field: str, index: SplitIndex, episodes_file: Path, split: str,
                   parse_instruction: InstructionParser, space: dict, keep, extra, gt_file: Path) -> Episode | None:
    """One record as an Episode (None when ``keep`` leaves it out)."""
    label, episode_id = episode_label(index_field, record), record_id(record)
    with episode_fields(episodes_file, label, episode_id):
        fields = common_fields(record)
        text, instruction_extra = parse_instruction(required(record, "instruction"))
        first = index.earlier_file(fields["episode_id"], episodes_file)
        if first is not None:
            raise FieldError("episode_id", "duplicate episode id" if first == episodes_file
                             else f"duplicate episode id: {first.name} has it too")
    if keep is not None and not keep(instruction_extra):
        return None
    motion, motion_file, motion_label = {}, episodes_file, label
    entry = index.ground_truth(fields["episode_id"]) if index.has_ground_truth else None
    if entry is not None:
        motion_file, motion_label = gt_file, f'["{fields["episode_id"]}"]'
        with episode_fields(gt_file, motion_label, episode_id):
            motion = gt_fields(entry, index.caps.episode_actions)
    with episode_fields(motion_file, motion_label, episode_id):
        fields["extra"] = {**(extra or {}), **fields["extra"], **instruction_extra}
        return Episode(split=split, instruction=text, **space, **fields, **motion)


def episode_records(episodes_file: Path, caps: SizeCaps, on_read: ReadReporter | None = None):
    """The records of the file's "episodes" list, streamed (see ``jsonstream``)."""
    with episode_fields(episodes_file, ""):
        yield from array_items(episodes_file, "episodes", "episodes", caps, on_read)


def common_fields(record) -> dict:
    """Episode fields shared by R2R-CE and RxR-CE records, as Episode keyword arguments."""
    episode_id = as_id(required(record, "episode_id"), "episode_id")
    trajectory_id = record.get("trajectory_id")
    goals, radius = as_goals(record.get("goals") or [], "goals")
    info = record.get("info")
    extra = {}
    if isinstance(info, dict) and is_number(info.get("geodesic_distance")):
        extra["geodesic_distance"] = float(info["geodesic_distance"])
    scene_id = as_text(required(record, "scene_id"), "scene_id")
    if not scene_id:
        raise FieldError("scene_id", "empty")
    return {
        "episode_id": episode_id,
        "trajectory_id": episode_id if trajectory_id is None else as_id(trajectory_id, "trajectory_id"),
        "scene_id": scene_id,
        "start": Pose(as_point(required(record, "start_position"), "start_position"),
                      as_yaw(required(record, "start_rotation"), "start_rotation")),
        "goals": goals,
        "goal_radius": DEFAULT_GOAL_RADIUS if radius is None else radius,
        "reference_path": as_points(record.get("reference_path") or [], "reference_path"),
        "extra": extra,
    }


def gt_fields(entry, max_actions: int | None = None) -> dict:
    """Episode keyword arguments ``actions`` and ``locations`` from a ground-truth entry (at most
    ``max_actions`` actions)."""
    actions = as_actions(required(entry, "actions"), "actions", max_actions)
    locations = as_points(required(entry, "locations"), "locations")
    forward_steps = entry.get("forward_steps")
    if forward_steps is not None and forward_steps != actions.count(FORWARD):
        raise FieldError("forward_steps", f"is {forward_steps!r} but the actions hold {actions.count(FORWARD)} "
                                          "forwards")
    return {"actions": actions, "locations": locations}
