"""Policies that drive the agent in closed loop (``dataforge.dagger``): the user's model, or a built-in one.

A policy is made by a factory named in the recipe (``dagger.policy``): a built-in name (``expert``, ``random``,
``perturbed``, ``replay``), a name that a package declares in the entry-point group ``dataforge.policies``, one
given to ``register_policy``, or a ``"package.module:factory"`` path. The factory is called once per worker
process, ``factory(worker_index, device, **dagger.policy_settings)`` (so a GPU model loads once per worker, on
the device the recipe's ``dagger.device`` names), and returns an object with

    reset(episode) -> None                       # an episode starts (a dataforge Episode)
    act(observations) -> actions                 # a list of Observation in, one entry per observation out

batched over the episodes a worker runs at once. Each returned entry is an action id (STOP=0 FORWARD=1 LEFT=2
RIGHT=3) or a non-empty sequence of them, queued and taken one per step before the policy is asked again (as
StreamVLN's model returns several). A policy may set ``observes`` (a set of "rgb", "depth", "frames"), the
images it reads: the loop renders only those (default {"rgb"}; the scripted built-ins read none).
"""
from __future__ import annotations

import operator
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Callable, Protocol

import numpy as np

from ..actions import FORWARD, LEFT, RIGHT, STOP
from ..geometry import Pose
from ..registry import Registry
from ..trajectories.episode import Episode

ENTRY_POINT_GROUP = "dataforge.policies"
ACTIONS = (STOP, FORWARD, LEFT, RIGHT)  # what a policy may return: VLN-CE's R2R action space
OBSERVABLE = ("rgb", "depth", "frames")
DEFAULT_OBSERVES = frozenset({"rgb"})

POLICIES = Registry(ENTRY_POINT_GROUP, {
    "expert": "dataforge.policies.builtin:expert",
    "random": "dataforge.policies.builtin:random_policy",
    "perturbed": "dataforge.policies.builtin:perturbed",
    "replay": "dataforge.policies.builtin:replay",
}, field="dagger.policy", kind="policy")


@dataclass(frozen=True, eq=False)
class Observation:
    """What the agent sees at one decision of one episode.

    episode_id: the episode (as given to ``reset``). step: primitive actions taken so far. pose: the body's
    pose (position in metres, yaw in radians, Habitat frame). instruction and instruction_tokens (R2R-CE's
    token ids, RxR-CE's token strings; () where the episode has none). rgb: (H, W, 3) uint8 at the recipe's
    camera, None unless the policy observes "rgb"; depth: (H, W) float32 z-depth in metres (0 = no hit) where
    it observes "depth"; frames: the RGB frames of every earlier step, oldest first, where it observes "frames".
    expert_action: the expert's next primitive from this pose, for scripted policies (``expert``,
    ``perturbed``); a learned policy must not read it.
    """

    episode_id: str
    step: int
    pose: Pose
    instruction: str
    instruction_tokens: tuple[int | str, ...]
    expert_action: int
    rgb: np.ndarray | None = None
    depth: np.ndarray | None = None
    frames: tuple[np.ndarray, ...] = field(default=())


class Policy(Protocol):
    def reset(self, episode: Episode) -> None: ...

    def act(self, observations: list[Observation]) -> list[int | Sequence[int]]: ...


PolicyFactory = Callable[..., Policy]


def register_policy(name: str, factory: PolicyFactory | str) -> None:
    """Make ``factory`` (``factory(worker_index, device, **settings)``, or its "module:attribute" path)
    available as ``dagger.policy: name``."""
    POLICIES.register(name, factory)


def available_policies() -> list[str]:
    return POLICIES.names()


def policy_factory(name: str) -> PolicyFactory:
    """The factory that ``dagger.policy: name`` stands for: a registered or built-in name, an entry point of
    ``dataforge.policies``, or a "package.module:factory" path; InputError (naming dagger.policy) when none."""
    from ..errors import InputError

    if ":" in name and name not in POLICIES.registered:
        module, _, attribute = name.partition(":")
        try:
            from importlib import import_module
            factory = getattr(import_module(module), attribute)
        except (ImportError, AttributeError) as err:
            # the module itself not found (not one it imports): say where Python looks, not the current folder
            lost = isinstance(err, ModuleNotFoundError) and f"{module}.".startswith(f"{err.name}.")
            raise InputError("", POLICIES.field, f"cannot load policy factory {name!r}: {err}"
                             + (" (install its package, or put its folder in PYTHONPATH)" if lost else "")) from None
    else:
        factory = POLICIES.load(name)
    if not callable(factory):
        raise InputError("", POLICIES.field, f"policy factory {name!r} is not callable")
    return factory


def observes(policy: Any) -> frozenset[str]:
    """The images ``policy`` reads (its ``observes``, default {"rgb"}); ValueError for an unknown one, or for
    an object that is no policy (without a callable ``reset`` and ``act``)."""
    missing = [name for name in ("reset", "act") if not callable(getattr(policy, name, None))]
    if missing:
        raise ValueError(f"made a {type(policy).__name__} without {' and '.join(f'{m}()' for m in missing)}: "
                         "a policy has reset(episode) and act(observations)")
    wanted = getattr(policy, "observes", DEFAULT_OBSERVES)
    wanted = frozenset((wanted,) if isinstance(wanted, str) else wanted)  # "rgb" is one name, not three letters
    unknown = sorted(wanted - set(OBSERVABLE))
    if unknown:
        raise ValueError(f"observes unknown images {unknown}; known: {', '.join(OBSERVABLE)}")
    return wanted


def action_queue(entry: Any) -> list[int]:
    """The primitives one entry of ``act``'s answer stands for, in order; ValueError naming what is wrong
    (not an action id, an empty sequence)."""
    items = [entry]
    if _action_id(entry) is None and not isinstance(entry, (str, bytes)):
        try:
            items = list(entry)
        except TypeError:  # not a sequence (a float, None, a 0-d float tensor): an unknown action, below
            pass
    if not items:
        raise ValueError("returned an empty action sequence")
    queue = []
    for item in items:
        action = _action_id(item)
        if action not in ACTIONS:
            raise ValueError(f"returned an unknown action {item!r} (expected one of {list(ACTIONS)}: "
                             "STOP FORWARD LEFT RIGHT)")
        queue.append(action)
    return queue


def _action_id(item: Any) -> int | None:
    """``item`` as an integer when it is one (a Python, NumPy or 0-d tensor integer: what ``__index__``
    converts, as a model's ``argmax`` gives), else None; a bool is not an action."""
    if isinstance(item, (bool, np.bool_)) or "bool" in str(getattr(item, "dtype", "")):  # torch.bool too
        return None
    try:
        return operator.index(item)
    except TypeError:
        return None
