"""RxR-CE episodes (``{split}_{role}.json.gz`` + ``{split}_{role}_gt.json.gz``): the R2R-CE layout with
multilingual instructions, 30 degree turns and 30 degree looks.

As VLN-CE reads them (``habitat_extensions/task.py``, ``RxRVLNCEDatasetV1``): one file per annotation role,
several roles (or ``"*"``, all of them) read one after the other into one set of episodes, whose ids must then
be unique across the files; the instruction's ``instruction_text``, ``instruction_id``, ``language``,
``annotator_id``, ``edit_distance``, ``timed_instruction`` and ``instruction_tokens`` (strings, as it declares them)
(``ExtendedInstructionData``). The action space is ``rxr_vlnce_english_task.yaml``'s: ``TURN_ANGLE: 30``,
``TILT_ANGLE: 30``, ``POSSIBLE_ACTIONS: [STOP, MOVE_FORWARD, TURN_LEFT, TURN_RIGHT, LOOK_UP, LOOK_DOWN]``, and
the forward step is habitat-lab's default 0.25 m.
"""
from __future__ import annotations

import functools
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path

from dataforge.errors import InputError
from dataforge.recipe import DEFAULT_SIZE_CAPS, SizeCaps
from dataforge.trajectories.episode import Episode
from dataforge.trajectories.fields import (InvalidHandler, ReadReporter, as_id, as_instruction, as_text,
                                           as_token_strings, check_step_sizes, is_number, required)
from dataforge.trajectories.r2r_ce import (OPTIONAL_INSTRUCTION_FIELDS, action_space, locate_split_file,
                                           optional_fields, optional_instruction_fields, vlnce_episodes)
from dataforge.trajectories.split_index import SplitIndex

LANGUAGES = ("en-US", "en-IN", "hi-IN", "te-IN")
ROLES = ("guide", "follower")
ALL_ROLES = "*"
# RxR-CE's tokens are strings (VLN-CE's ExtendedInstructionData.instruction_tokens: List[str]); R2R-CE's are ids
RXR_INSTRUCTION_FIELDS = {**OPTIONAL_INSTRUCTION_FIELDS, "instruction_tokens": as_token_strings}


def read_rxr_ce(path, split: str | None = None, role: str | Iterable[str] = "guide",
                languages: Iterable[str] | str | None = None, forward_step: float = 0.25, turn_deg: float = 30.0,
                tilt_deg: float | None = 30.0, instruction_fields: Iterable[str] = (),
                on_invalid: InvalidHandler | None = None, size_caps: SizeCaps = DEFAULT_SIZE_CAPS,
                on_ground_truth: Callable[[int], None] | None = None,
                on_read: ReadReporter | None = None) -> Iterator[Episode]:
    """Stream the episodes of an RxR-CE split for the annotation ``role``: "guide", "follower", a list of them
    (read in that order) or "*" (both, guide first).

    ``path`` is the ``{split}_{role}.json.gz`` file (one role only) or a directory holding it (directly or in
    ``{split}/``). ``languages`` keeps only instructions in those of en-US, en-IN, hi-IN, te-IN (None keeps
    all). ``tilt_deg``: degrees per LOOK_UP / LOOK_DOWN (None refuses them). ``extra`` carries role, language,
    instruction_id, annotator_id and edit_distance (when given), and the ``instruction_fields`` asked for of
    timed_instruction and instruction_tokens (when the instruction has them).
    ``on_invalid(error)``, ``size_caps``, ``on_ground_truth(entries)``, ``on_read``: see
    :func:`dataforge.trajectories.r2r_ce.vlnce_episodes`.
    """
    roles = role_list(role)
    check_step_sizes(forward_step, turn_deg, tilt_deg)
    wanted = language_filter(languages)
    parse = functools.partial(rxr_instruction, keep=optional_fields(instruction_fields,
                                                                    tuple(OPTIONAL_INSTRUCTION_FIELDS)),
                              max_chars=size_caps.instruction_chars)
    files = [role_file(path, split, r, len(roles)) for r in roles]
    keep = None if wanted is None else (lambda extra: extra["language"] in wanted)
    return role_episodes(roles, files, parse, action_space(forward_step, turn_deg, tilt_deg), keep, on_invalid,
                         size_caps, on_ground_truth, on_read)


def role_episodes(roles, files, parse, space: dict, keep, on_invalid, caps: SizeCaps,
                  on_ground_truth=None, on_read: ReadReporter | None = None) -> Iterator[Episode]:
    """The episodes of each role's ``(file, split)`` in turn, their ids unique across the files (one
    ``SplitIndex`` for all of them)."""
    index = SplitIndex(None, caps)
    try:
        for role, (episodes_file, role_split) in zip(roles, files):
            yield from vlnce_episodes(episodes_file, role_split, parse, space, keep, extra={"role": role},
                                      on_invalid=on_invalid, index=index, caps=caps,
                                      on_ground_truth=on_ground_truth, on_read=on_read)
    finally:
        index.close()


def role_list(role) -> tuple[str, ...]:
    """The roles that ``role`` ("guide", "follower", "*" or a list of the first two) stands for, in order."""
    if role == ALL_ROLES:
        return ROLES
    roles = (role,) if isinstance(role, str) else tuple(role) if isinstance(role, Iterable) else (role,)
    unknown = [r for r in roles if r not in ROLES]
    if unknown or not roles or len(set(roles)) < len(roles):
        problem = (f"unknown role(s) {unknown}" if unknown else "no role given" if not roles
                   else f"a role is listed twice in {list(roles)}")
        raise InputError("", "role", f"{problem}; expected one of {ROLES}, a list of them or {ALL_ROLES!r}")
    return roles


def role_file(path, split: str | None, role: str, num_roles: int) -> tuple[Path, str]:
    """The ``{split}_{role}.json.gz`` file of ``role`` that ``path`` names or holds, and the split's name."""
    if Path(path).is_file():
        stem = Path(path).name.split(".")[0]
        if num_roles > 1:
            raise InputError(path, "role", f"{num_roles} roles cannot be read from one file; give the folder "
                                           "holding their {split}_{role}.json.gz files")
        other = next((r for r in ROLES if r != role and stem.endswith(f"_{r}")), None)
        if other is not None:
            raise InputError(path, "role", f"this is a {other} file, but the role to read is {role!r}")
    return locate_split_file(path, split, f"_{role}")


def language_filter(languages) -> frozenset[str] | None:
    if languages is None:
        return None
    codes = [languages] if isinstance(languages, str) else list(languages)
    unknown = [code for code in codes if code not in LANGUAGES]
    if unknown or not codes:
        problem = f"unknown language code(s) {unknown}" if unknown else "no language given"
        raise InputError("", "languages", f"{problem}; expected some of {LANGUAGES} (or none to keep all)")
    return frozenset(codes)


def rxr_instruction(value, keep: tuple[str, ...] = (),
                    max_chars: int = DEFAULT_SIZE_CAPS.instruction_chars) -> tuple[str, dict]:
    """(instruction text, {language, instruction_id, annotator_id[, edit_distance][, the ``keep`` optional
    fields]}) of an RxR instruction."""
    field = "instruction"
    extra = {
        "language": as_text(required(value, "language", field), f"{field}.language"),
        "instruction_id": as_id(required(value, "instruction_id", field), f"{field}.instruction_id"),
        "annotator_id": as_id(required(value, "annotator_id", field), f"{field}.annotator_id"),
    }
    if is_number(value.get("edit_distance")):
        extra["edit_distance"] = float(value["edit_distance"])
    text = as_instruction(required(value, "instruction_text", field), f"{field}.instruction_text", max_chars)
    return text, {**extra, **optional_instruction_fields(value, keep, RXR_INSTRUCTION_FIELDS)}
