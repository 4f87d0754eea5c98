"""RxR-CE episodes (``{split}_{role}.json.gz`` + ``{split}_{role}_gt.json.gz``): the R2R-CE layout with
multilingual instructions and 30 degree turns."""
from __future__ import annotations

from collections.abc import Iterable, Iterator

from dataforge.errors import InputError
from dataforge.trajectories.episode import Episode
from dataforge.trajectories.fields import (InvalidHandler, as_id, as_instruction, as_text, check_step_sizes, is_number,
                                           required)
from dataforge.trajectories.r2r_ce import locate_split_file, vlnce_episodes

LANGUAGES = ("en-US", "en-IN", "hi-IN", "te-IN")
ROLES = ("guide", "follower")


def read_rxr_ce(path, split: str | None = None, role: str = "guide", languages: Iterable[str] | str | None = None,
                forward_step: float = 0.25, turn_deg: float = 30.0,
                on_invalid: InvalidHandler | None = None) -> Iterator[Episode]:
    """Stream the episodes of an RxR-CE split for one annotation ``role`` ("guide" or "follower").

    ``path`` is the ``{split}_{role}.json.gz`` file or a directory holding it (directly or in ``{split}/``).
    ``languages`` keeps only instructions in those of en-US, en-IN, hi-IN, te-IN (None keeps all).
    ``extra`` carries role, language, instruction_id, annotator_id and edit_distance (when given).
    ``on_invalid(error)``: see :func:`dataforge.trajectories.r2r_ce.vlnce_episodes`.
    """
    if role not in ROLES:
        raise InputError("", "role", f"unknown role {role!r}; expected one of {ROLES}")
    check_step_sizes(forward_step, turn_deg)
    wanted = language_filter(languages)
    episodes_file, split = locate_split_file(path, split, f"_{role}")
    keep = None if wanted is None else (lambda extra: extra["language"] in wanted)
    return vlnce_episodes(episodes_file, split, rxr_instruction, forward_step, turn_deg, keep,
                          extra={"role": role}, on_invalid=on_invalid)


def language_filter(languages) -> frozenset[str] | None:
    if languages is None:
        return None
    codes = [languages] if isinstance(languages, str) else list(languages)
    unknown = [code for code in codes if code not in LANGUAGES]
    if unknown or not codes:
        problem = f"unknown language code(s) {unknown}" if unknown else "no language given"
        raise InputError("", "languages", f"{problem}; expected some of {LANGUAGES} (or none to keep all)")
    return frozenset(codes)


def rxr_instruction(value) -> tuple[str, dict]:
    """(instruction text, {language, instruction_id, annotator_id[, edit_distance]}) of an RxR instruction."""
    field = "instruction"
    extra = {
        "language": as_text(required(value, "language", field), f"{field}.language"),
        "instruction_id": as_id(required(value, "instruction_id", field), f"{field}.instruction_id"),
        "annotator_id": as_id(required(value, "annotator_id", field), f"{field}.annotator_id"),
    }
    if is_number(value.get("edit_distance")):
        extra["edit_distance"] = float(value["edit_distance"])
    return as_instruction(required(value, "instruction_text", field), f"{field}.instruction_text"), extra
