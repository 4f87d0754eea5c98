"""Primitive VLN-CE actions, merging runs of them into labelled steps, and future-action labels.

Primitive ids are the Habitat VLN-CE ones: STOP=0, FORWARD=1, LEFT=2, RIGHT=3, and RxR-CE's LOOK_UP=4,
LOOK_DOWN=5 (habitat-lab's v1 action space: the sensors pitch ``TILT_ANGLE`` degrees about their x axis, the
body stays). A run of equal primitives is merged into chunks of at most ``max_merge`` (7 forwards of 0.25 m ->
75, 75, 25 cm; looks merge as turns do); every STOP stands alone.
"""
from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

import numpy as np

from dataforge.errors import InputError

STOP, FORWARD, LEFT, RIGHT, LOOK_UP, LOOK_DOWN = 0, 1, 2, 3, 4, 5
PRIMITIVES = (STOP, FORWARD, LEFT, RIGHT, LOOK_UP, LOOK_DOWN)
LOOKS = (LOOK_UP, LOOK_DOWN)
KINDS = {STOP: "stop", FORWARD: "forward", LEFT: "left", RIGHT: "right", LOOK_UP: "look_up",
         LOOK_DOWN: "look_down"}
UNITS = {"forward": "cm", "left": "degrees", "right": "degrees", "look_up": "degrees", "look_down": "degrees",
         "stop": None}


DEFAULT_WORDING = MappingProxyType({
    "forward": "move forward {amount} cm",
    "left": "turn left {amount} degrees",
    "right": "turn right {amount} degrees",
    "look_up": "look up {amount} degrees",
    "look_down": "look down {amount} degrees",
    "stop": "stop",
})


@dataclass(frozen=True)
class ActionSpace:
    """Step sizes of the primitive actions, how many merge into one step, and how a step is worded.

    ``tilt_step_deg`` is the pitch of one LOOK_UP / LOOK_DOWN; None for an action space without them (R2R-CE).
    ``wording`` maps a kind (forward, left, right, look_up, look_down, stop) to a ``str.format`` template whose
    ``{amount}`` is centimetres for forward and degrees for turns and looks (stop has none); kinds left out keep
    their default.
    """

    forward_step_m: float = 0.25
    turn_step_deg: float = 15.0
    tilt_step_deg: float | None = None
    max_merge: int = 3
    wording: Mapping[str, str] = field(default_factory=lambda: DEFAULT_WORDING)

    def __post_init__(self):
        for name in ("forward_step_m", "turn_step_deg", "tilt_step_deg"):
            value = getattr(self, name)
            if value is None and name == "tilt_step_deg":
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 < value < math.inf:
                raise InputError("", f"action_space.{name}", f"must be a positive number, got {value!r}")
        if isinstance(self.max_merge, bool) or not isinstance(self.max_merge, int) or self.max_merge < 1:
            raise InputError("", "action_space.max_merge", f"must be an integer >= 1, got {self.max_merge!r}")
        if not isinstance(self.wording, Mapping):
            raise InputError("", "action_space.wording", f"expected a mapping of kind to template, got "
                                                         f"{type(self.wording).__name__}")
        unknown = set(self.wording) - set(DEFAULT_WORDING)
        if unknown:
            raise InputError("", "action_space.wording", f"unknown kinds {sorted(unknown)}; expected some of "
                                                         f"{list(DEFAULT_WORDING)}")
        wording = {**DEFAULT_WORDING, **self.wording}
        for kind, template in wording.items():
            try:
                template.format(amount=0)
            except (AttributeError, IndexError, KeyError, ValueError) as err:
                raise InputError("", f"action_space.wording.{kind}", "not a format string with at most an "
                                 f"{{amount}} field: {template!r} ({err})") from None
        object.__setattr__(self, "wording", MappingProxyType(wording))

    def amount(self, kind: str, count: int) -> float | None:
        """Size of ``count`` primitives of ``kind``: centimetres for forward, degrees for turns and looks, None
        for stop. ValueError for a look in an action space without a tilt step."""
        if kind == "forward":
            return round(count * self.forward_step_m * 100.0, 6)
        if kind in ("left", "right"):
            return round(count * self.turn_step_deg, 6)
        if kind in ("look_up", "look_down"):
            if self.tilt_step_deg is None:
                raise ValueError(f"{kind} in an action space without a tilt step (tilt_step_deg is None)")
            return round(count * self.tilt_step_deg, 6)
        return None

    def describe(self, kind: str, amount: float | None) -> str:
        """The instruction text of one merged step, e.g. ``"turn left 45 degrees"``."""
        return self.wording[kind].format(amount="" if amount is None else f"{amount:g}")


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


def merge(actions, space: ActionSpace = ActionSpace()) -> list[MergedAction]:
    """Merge primitive ``actions`` (sequence of ids) into steps of at most ``space.max_merge`` equal primitives.

    Every STOP is its own step. The merged steps cover the primitives in order without gaps.
    """
    a = np.asarray(actions, dtype=np.int64).reshape(-1)
    if a.size == 0:
        return []
    unknown = ~np.isin(a, PRIMITIVES)
    if unknown.any():
        raise ValueError(f"unknown action id {int(a[unknown][0])} (expected one of {PRIMITIVES})")
    index = np.arange(a.size)
    run_starts_here = np.ones(a.size, dtype=bool)
    run_starts_here[1:] = (a[1:] != a[:-1]) | (a[1:] == STOP)
    run_start = np.maximum.accumulate(np.where(run_starts_here, index, 0))
    starts = np.flatnonzero((index - run_start) % space.max_merge == 0)
    counts = np.diff(np.append(starts, a.size))
    merged = []
    for start, count in zip(starts.tolist(), counts.tolist()):
        kind = KINDS[int(a[start])]
        amount = space.amount(kind, count)
        merged.append(MergedAction(kind, count, amount, UNITS[kind], start, space.describe(kind, amount)))
    return merged


def future_labels(merged: list[MergedAction], t: int, k: int = 3,
                  space: ActionSpace = ActionSpace()) -> list[MergedAction]:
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
            stop = MergedAction("stop", 1, None, None, end, space.describe("stop", None))
        labels += [stop] * (k - len(labels))
    return labels
