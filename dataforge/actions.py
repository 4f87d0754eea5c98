"""Primitive VLN-CE actions, merging runs of them into labelled steps, and future-action labels.

Primitive ids are the Habitat VLN-CE ones: STOP=0, FORWARD=1, LEFT=2, RIGHT=3, and RxR-CE's LOOK_UP=4,
LOOK_DOWN=5 (habitat-lab's v1 action space: the sensors pitch ``TILT_ANGLE`` degrees about their x axis, the
body stays). A run of equal primitives is merged into chunks of at most ``max_merge`` (7 forwards of 0.25 m ->
75, 75, 25 cm; looks merge as turns do); every STOP stands alone. Step sizes, merging and wording are a
``recipe.ActionsConfig`` (``recipe.actions``), called ``space`` here; its ``tilt_step_deg`` is None for an
action space without looks (R2R-CE).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dataforge.recipe import ActionsConfig, Recipe

STOP, FORWARD, LEFT, RIGHT, LOOK_UP, LOOK_DOWN = 0, 1, 2, 3, 4, 5
PRIMITIVES = (STOP, FORWARD, LEFT, RIGHT, LOOK_UP, LOOK_DOWN)
LOOKS = (LOOK_UP, LOOK_DOWN)
KINDS = {STOP: "stop", FORWARD: "forward", LEFT: "left", RIGHT: "right", LOOK_UP: "look_up",
         LOOK_DOWN: "look_down"}
UNITS = {"forward": "cm", "left": "degrees", "right": "degrees", "look_up": "degrees", "look_down": "degrees",
         "stop": None}


def step_amount(space: ActionsConfig, kind: str, count: int) -> float | None:
    """Size of ``count`` primitives of ``kind``: centimetres for forward, degrees for turns and looks, None for
    stop. ValueError for a look in a space without a tilt step (``tilt_step_deg`` None)."""
    if kind == "forward":
        return round(count * space.forward_step_m * 100.0, 6)
    if kind in ("left", "right"):
        return round(count * space.turn_step_deg, 6)
    if kind in ("look_up", "look_down"):
        if space.tilt_step_deg is None:
            raise ValueError(f"{kind} in an action space without a tilt step (tilt_step_deg is None)")
        return round(count * space.tilt_step_deg, 6)
    return None


def step_text(space: ActionsConfig, kind: str, amount: float | None) -> str:
    """The instruction text of one merged step in ``space.wording``, e.g. ``"turn left 45 degrees"``."""
    return space.wording[kind].format(amount="" if amount is None else f"{amount:g}")


@dataclass(frozen=True)
class MergedAction:
    """One merged step: ``count`` equal primitives starting at primitive index ``start``.

    ``amount`` is in ``unit`` ("cm" for forward, "degrees" for turns and looks); both are None for stop.
    """

    kind: str
    count: int
    amount: float | None
    unit: str | None
    start: int
    text: str

    def to_dict(self) -> dict:
        """The structured label: {"kind", "amount", "unit", "text"}."""
        return {"kind": self.kind, "amount": self.amount, "unit": self.unit, "text": self.text}


def merge(actions, space: ActionsConfig = ActionsConfig()) -> list[MergedAction]:
    """Merge primitive ``actions`` (sequence of ids) into steps of at most ``space.max_merge`` equal primitives.

    Every STOP is its own step. The merged steps cover the primitives in order without gaps.
    """
    a, starts = merged_starts(actions, space.max_merge)
    counts = np.diff(np.append(starts, a.size))
    merged = []
    for start, count in zip(starts.tolist(), counts.tolist()):
        kind = KINDS[int(a[start])]
        amount = step_amount(space, kind, count)
        merged.append(MergedAction(kind, count, amount, UNITS[kind], start, step_text(space, kind, amount)))
    return merged


def merged_starts(actions, max_merge: int) -> tuple[np.ndarray, np.ndarray]:
    """``actions`` as an int64 array, and the index of the first primitive of each of its merged steps (runs of
    at most ``max_merge`` equal primitives, every STOP its own step); ValueError on an unknown action id."""
    a = np.asarray(actions, dtype=np.int64).reshape(-1)
    unknown = (a < 0) | (a >= len(PRIMITIVES))  # ids are 0 .. len - 1 (np.isin costs 10x more)
    if unknown.any():
        raise ValueError(f"unknown action id {int(a[unknown][0])} (expected one of {PRIMITIVES})")
    index = np.arange(a.size)
    run_starts_here = np.ones(a.size, dtype=bool)
    run_starts_here[1:] = (a[1:] != a[:-1]) | (a[1:] == STOP)
    run_start = np.maximum.accumulate(np.where(run_starts_here, index, 0))
    return a, np.flatnonzero((index - run_start) % max_merge == 0)


def future_labels(merged: list[MergedAction], t: int, k: int = Recipe.future_actions,
                  space: ActionsConfig = ActionsConfig()) -> list[MergedAction]:
    """The ``k`` merged actions from step ``t`` on (``t`` included: the action to take now, then the next ones).

    Past the end the list is padded with stop: the last step when it is a stop, else a stop worded by ``space``.
    """
    if not 0 <= t < max(len(merged), 1):
        raise IndexError(f"step {t} is outside the {len(merged)} merged steps")
    labels = list(merged[t:t + k])
    if len(labels) < k:
        if merged and merged[-1].kind == "stop":
            stop = merged[-1]
        else:
            end = merged[-1].start + merged[-1].count if merged else 0
            stop = MergedAction("stop", 1, None, None, end, step_text(space, "stop", None))
        labels += [stop] * (k - len(labels))
    return labels
