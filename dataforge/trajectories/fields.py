"""Checked conversion of parsed JSON values into episode fields.

Every ``as_*`` function raises :class:`FieldError` naming the field relative to its episode; readers prefix
that with the file and the episode (``episodes[12] (episode_id=457).start_rotation``) via
:func:`episode_fields`, which turns it into the one user-facing :class:`~dataforge.errors.InputError`.
"""
from __future__ import annotations

import gzip
import json
import math
import os
import zlib
from collections.abc import Callable
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from dataforge.actions import PRIMITIVES
from dataforge.errors import InputError
from dataforge.geometry import quaternion_to_yaw
from dataforge.recipe import DEFAULT_SIZE_CAPS


# A reader's ``on_invalid(error)``: receives the InputError of a malformed episode, which is then left out.
InvalidHandler = Callable[[InputError], None]
# on_read(path, bytes_read, file_bytes): how far into an episode file on disk (compressed, for a gzip) a reader
# is (progress)
ReadReporter = Callable[[Path, int, int], None]


def disk_file(stream):
    """The file on disk that ``stream`` reads (under a gzip, the compressed file) and its size in bytes: its
    ``tell()`` is what a ReadReporter is told."""
    file = stream.fileobj if isinstance(stream, gzip.GzipFile) else stream
    return file, os.fstat(file.fileno()).st_size


class FieldError(ValueError):
    """A bad value in one field of an episode; ``field`` is relative to the episode, e.g. ``locations[3]``."""

    def __init__(self, field: str, message: str):
        self.field = field
        self.message = message
        super().__init__(f"{field}: {message}" if field else message)


@contextmanager
def episode_fields(file, prefix: str, episode_id: str | None = None):
    """Turn a :class:`FieldError` raised inside the block into an ``InputError(file, prefix.field, message)``
    of the episode ``episode_id`` (None: not known, or not about one episode)."""
    try:
        yield
    except FieldError as err:
        field = f"{prefix}.{err.field}" if prefix and err.field else prefix or err.field
        raise InputError(file, field, err.message, episode_id=episode_id) from None


def record_id(record) -> str | None:
    """The episode id a record carries, as text; None when it has no usable one."""
    episode_id = record.get("episode_id") if isinstance(record, dict) else None
    if isinstance(episode_id, (int, str)) and not isinstance(episode_id, bool):
        return str(episode_id)
    return None


def episode_label(index_field: str, record) -> str:
    """``episodes[12] (episode_id=457)``: where an episode sits in its file, and its id when it has one."""
    episode_id = record_id(record)
    return index_field if episode_id is None else f"{index_field} (episode_id={episode_id})"


def open_bytes(path: Path) -> bytes:
    """The content of ``path``, gunzipped when its name ends in ``.gz``; InputError when unreadable."""
    try:
        if path.suffix == ".gz":
            with gzip.open(path, "rb") as f:
                return f.read()
        return path.read_bytes()
    except FileNotFoundError:
        raise InputError(path, "", "file not found") from None
    except (OSError, EOFError, zlib.error) as err:
        raise InputError(path, "", f"cannot read: {err or type(err).__name__}") from None


def decode_json(text: bytes | str, file, field: str = ""):
    """Parsed JSON; InputError naming ``file`` and ``field`` when it is not valid UTF-8 JSON."""
    try:
        return json.loads(text)
    except json.JSONDecodeError as err:
        raise InputError(file, field, f"invalid JSON: {err.msg} at line {err.lineno} column {err.colno}") from None
    except UnicodeDecodeError as err:
        raise InputError(file, field, f"not UTF-8 text: {err.reason} at byte {err.start}") from None
    except RecursionError:
        raise InputError(file, field, "JSON nested too deeply") from None


def load_json(path) -> object:
    """The parsed content of a ``.json`` or ``.json.gz`` file."""
    path = Path(path)
    return decode_json(open_bytes(path), path)


def required(record, key: str, field: str = ""):
    """``record[key]``; FieldError when ``record`` is not an object or lacks ``key``."""
    if not isinstance(record, dict):
        raise FieldError(field, f"expected an object, got {type_name(record)}")
    if key not in record:
        raise FieldError(join(field, key), "missing")
    return record[key]


def join(field: str, key: str) -> str:
    return f"{field}.{key}" if field else key


def type_name(value) -> str:
    return {dict: "an object", list: "a list", str: "a string", bool: "a boolean", type(None): "null"}.get(
        type(value), "a number")


def is_number(value) -> bool:
    kind = type(value)
    return kind is float or kind is int or (isinstance(value, (int, float)) and kind is not bool)


def as_id(value, field: str) -> str:
    """An id: an integer or a non-empty string, returned as a string."""
    if isinstance(value, int) and not isinstance(value, bool):
        return str(value)
    if isinstance(value, str) and value:
        return value
    raise FieldError(field, f"expected an integer or a non-empty string, got {type_name(value)}")


def as_text(value, field: str) -> str:
    if not isinstance(value, str):
        raise FieldError(field, f"expected a string, got {type_name(value)}")
    return value


def as_instruction(value, field: str, max_chars: int = DEFAULT_SIZE_CAPS.instruction_chars) -> str:
    """An instruction's text: a string with something besides white space in it, at most ``max_chars`` long."""
    text = as_text(value, field)
    if not text.strip():
        raise FieldError(field, f"the instruction is empty: {short(text)}")
    if len(text) > max_chars:
        raise FieldError(field, f"{len(text)} characters, over the cap of {max_chars} on one instruction "
                                "(inputs.max_instruction_chars); raise it to read this episode")
    return text


def as_positive(value, field: str) -> float:
    if not is_number(value) or not 0 < value < math.inf:
        raise FieldError(field, f"expected a positive number, got {value!r}")
    return float(value)


def check_step_sizes(forward_step, turn_deg, tilt_deg=None) -> None:
    """InputError unless a reader's ``forward_step`` (metres), ``turn_deg`` and ``tilt_deg`` (None: no looks)
    options are positive numbers."""
    for name, value in (("forward_step", forward_step), ("turn_deg", turn_deg), ("tilt_deg", tilt_deg)):
        if value is None and name == "tilt_deg":
            continue
        try:
            as_positive(value, name)
        except FieldError as err:
            raise InputError("", name, err.message) from None


MAX_COORDINATE_M = 1e6  # no scene is 1000 km across; larger values only overflow the geometry that follows


def as_points(value, field: str) -> np.ndarray:
    """(N, 3) float64 positions in metres, each coordinate within +-MAX_COORDINATE_M, from a list of [x, y, z]."""
    if not isinstance(value, list):
        raise FieldError(field, f"expected a list of [x, y, z], got {type_name(value)}")
    if not _plain_triples(value):
        for i, point in enumerate(value):
            if not (isinstance(point, list) and len(point) == 3 and all(is_number(c) for c in point)):
                raise FieldError(f"{field}[{i}]", f"expected [x, y, z] numbers, got {short(point)}")
    try:
        points = np.array(value, dtype=np.float64).reshape(-1, 3)
    except OverflowError:
        points = np.full((len(value), 3), np.inf)
    bad = ~(np.abs(points) <= MAX_COORDINATE_M).all(axis=1)  # also catches inf and nan
    if bad.any():
        i = int(np.argmax(bad))
        raise FieldError(f"{field}[{i}]", f"position is not finite or beyond {MAX_COORDINATE_M:g} m "
                                          f"(MAX_COORDINATE_M): {short(value[i])}")
    return points


def _plain_triples(value: list) -> bool:
    """Whether ``value`` is a list of 3-lists of JSON numbers (``int`` or ``float`` themselves): the common case,
    checked in one pass; anything else (a number subclass, a wrong point) goes through the check point by point
    that names what is wrong."""
    return all(type(point) is list and len(point) == 3 for point in value) and \
        {type(c) for point in value for c in point} <= _JSON_NUMBERS


_JSON_NUMBERS = frozenset({int, float})


def as_point(value, field: str) -> np.ndarray:
    """(3,) float64 finite position in metres from [x, y, z]."""
    if not (isinstance(value, list) and len(value) == 3):
        raise FieldError(field, f"expected [x, y, z] numbers, got {short(value)}")
    try:
        return as_points([value], field)[0]
    except FieldError as err:
        raise FieldError(field, err.message) from None


def as_yaw(value, field: str) -> float:
    """Yaw in radians of a unit quaternion [x, y, z, w] that only rotates about +Y."""
    if not (isinstance(value, list) and len(value) == 4 and all(is_number(c) for c in value)):
        raise FieldError(field, f"expected a quaternion [x, y, z, w] of numbers, got {short(value)}")
    try:
        return quaternion_to_yaw(np.array(value, dtype=np.float64))
    except (ValueError, OverflowError) as err:
        raise FieldError(field, str(err)) from None


def as_actions(value, field: str, max_actions: int | None = None) -> tuple[int, ...]:
    """Primitive action ids (0 stop, 1 forward, 2 left, 3 right, 4 look up, 5 look down), at most
    ``max_actions`` of them (``check_length``)."""
    if not isinstance(value, list):
        raise FieldError(field, f"expected a list of action ids, got {type_name(value)}")
    check_length(value, field, max_actions, "primitive actions")
    if not ({type(a) for a in value} <= _INT and set(value) <= _PRIMITIVE_SET):
        for i, action in enumerate(value):
            if not isinstance(action, int) or isinstance(action, bool) or action not in PRIMITIVES:
                raise FieldError(f"{field}[{i}]", f"unknown action id {short(action)} (expected one of {PRIMITIVES})")
    return tuple(int(a) for a in value)


_INT, _PRIMITIVE_SET = frozenset({int}), frozenset(PRIMITIVES)


def check_length(value: list, field: str, limit: int | None, what: str) -> None:
    """FieldError when one episode's list ``value`` holds more than ``limit`` items (inputs.max_episode_actions:
    every item is a frame to render); None: no limit."""
    if limit is not None and len(value) > limit:
        raise FieldError(field, f"{len(value)} {what}, over the {limit} one episode may hold "
                                "(inputs.max_episode_actions)")


def as_tokens(value, field: str) -> list[int]:
    """Instruction token ids (R2R-CE's ``instruction_tokens``: indices into the split's vocabulary)."""
    if not isinstance(value, list) or not all(isinstance(t, int) and not isinstance(t, bool) for t in value):
        raise FieldError(field, f"expected a list of integer token ids, got {short(value)}")
    return list(value)


def as_token_strings(value, field: str) -> list[str]:
    """Instruction tokens as strings, as VLN-CE declares RxR-CE's (``ExtendedInstructionData.instruction_tokens:
    List[str]``); integer tokens are written as their decimal strings, one kind per list."""
    if not isinstance(value, list) or not (all(isinstance(t, int) and not isinstance(t, bool) for t in value)
                                           or all(isinstance(t, str) for t in value)):
        raise FieldError(field, f"expected a list of string (or integer) tokens, got {short(value)}")
    return [str(token) for token in value]


def as_timed_words(value, field: str) -> list[dict]:
    """RxR's ``timed_instruction``: [{"word", "start_time", "end_time"}], times in seconds (null when absent)."""
    if not isinstance(value, list):
        raise FieldError(field, f"expected a list of {{word, start_time, end_time}}, got {type_name(value)}")
    words = []
    for i, item in enumerate(value):
        word = as_text(required(item, "word", f"{field}[{i}]"), f"{field}[{i}].word")
        times = {}
        for key in ("start_time", "end_time"):
            time = item.get(key)
            if time is not None and not is_number(time):
                raise FieldError(f"{field}[{i}].{key}", f"expected seconds or null, got {short(time)}")
            times[key] = None if time is None else float(time)
        words.append({"word": word, **times})
    return words


def as_goals(value, field: str) -> tuple[np.ndarray, float | None]:
    """(G, 3) goal positions and their common radius (None without goals) from [{position, radius}]."""
    if not isinstance(value, list):
        raise FieldError(field, f"expected a list of {{position, radius}} objects, got {type_name(value)}")
    positions, radii = [], []
    for i, goal in enumerate(value):
        positions.append(as_point(required(goal, "position", f"{field}[{i}]"), f"{field}[{i}].position"))
        radii.append(as_positive(required(goal, "radius", f"{field}[{i}]"), f"{field}[{i}].radius"))
    if len(set(radii)) > 1:
        raise FieldError(field, f"goals with different radii {sorted(set(radii))} are not supported")
    return np.array(positions, dtype=np.float64).reshape(-1, 3), (radii[0] if radii else None)


def short(value, limit: int = 60) -> str:
    """``repr`` of a value cut to ``limit`` characters, for error messages."""
    text = json.dumps(value, default=repr) if isinstance(value, (list, dict)) else repr(value)
    return text if len(text) <= limit else text[:limit - 3] + "..."
