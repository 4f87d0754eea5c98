"""The built-in policies: ``expert`` (the loop's expert), ``random`` (seeded), ``perturbed`` (the expert with
the recovery deviations: wrong turns, skipped turns, extra forwards) and ``replay`` (actions read from a file,
for a model served elsewhere). Each factory takes ``(worker_index, device, **settings)``
(``dagger.policy_settings``)."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..actions import FORWARD, LEFT, RIGHT, STOP
from ..recipe import RecoveryConfig, section_from_dict
from ..recovery.rollouts import deviate, rollout_rng
from ..trajectories.episode import Episode
from . import Observation


class ExpertPolicy:
    """Takes the expert's action (``Observation.expert_action``): closed-loop metrics of the expert itself."""

    observes = frozenset()

    def reset(self, episode: Episode) -> None:
        pass

    def act(self, observations: list[Observation]) -> list[int]:
        return [o.expert_action for o in observations]


class RandomPolicy:
    """STOP with probability ``stop_probability`` at each decision, else FORWARD, LEFT or RIGHT uniformly;
    seeded from ``seed`` and the episode id, so an episode's actions are the same in every run."""

    observes = frozenset()

    def __init__(self, seed: int = 0, stop_probability: float = 0.02):
        if not 0.0 <= stop_probability <= 1.0:
            raise ValueError(f"stop_probability must be in [0, 1], got {stop_probability}")
        self.seed, self.stop_probability = int(seed), float(stop_probability)
        self._rngs: dict[str, np.random.Generator] = {}

    def reset(self, episode: Episode) -> None:
        self._rngs[str(episode.episode_id)] = rollout_rng(self.seed, str(episode.episode_id), 0)

    def act(self, observations: list[Observation]) -> list[int]:
        actions = []
        for o in observations:
            rng = self._rngs[o.episode_id]
            stop = rng.random() < self.stop_probability
            actions.append(STOP if stop else (FORWARD, LEFT, RIGHT)[int(rng.integers(3))])
        return actions


class PerturbedPolicy:
    """The expert with recovery's scripted deviations (``recovery.rollouts``): at each step outside a
    deviation one starts with probability ``beta``; ``deviations`` and ``max_burst`` as in the recipe's
    ``recovery`` section (defaults the same); seeded from ``seed`` and the episode id."""

    observes = frozenset()

    def __init__(self, seed: int = 0, beta: float = RecoveryConfig.beta,
                 deviations=RecoveryConfig.deviations, max_burst: int = RecoveryConfig.max_burst):
        # checked as the recipe's recovery section is (a probability, known deviations, ...)
        self.config = section_from_dict(RecoveryConfig, {"beta": beta, "deviations": list(deviations),
                                                         "max_burst": max_burst, "seed": seed},
                                        ".", "dagger.policy_settings")
        self._state: dict[str, list] = {}  # episode id -> [generator, deviation in progress]

    def reset(self, episode: Episode) -> None:
        self._state[str(episode.episode_id)] = [rollout_rng(self.config.seed, str(episode.episode_id), 0), None]

    def act(self, observations: list[Observation]) -> list[int]:
        actions = []
        for o in observations:
            state = self._state[o.episode_id]
            action, _, state[1] = deviate(state[1], o.expert_action, self.config, state[0])
            actions.append(action)
        return actions


class ReplayPolicy:
    """Actions read from ``path``, a JSON Lines file of ``{"episode_id": ..., "actions": [ids]}`` (one line per
    episode; a model served elsewhere writes it): each episode's actions are returned at once, as a queued
    sequence. An episode the file lacks is an error."""

    observes = frozenset()

    def __init__(self, path: str):
        self.path = Path(path).expanduser()
        self._actions: dict[str, list[int]] = {}
        with open(self.path, encoding="utf-8") as f:
            for number, line in enumerate(f, 1):
                if line.strip():
                    episode_id, actions = _replayed(line, f"{self.path} line {number}")
                    self._actions[episode_id] = actions
        self._pending: dict[str, list[int]] = {}

    def reset(self, episode: Episode) -> None:
        episode_id = str(episode.episode_id)
        if episode_id not in self._actions:
            raise KeyError(f"{self.path} has no actions for episode {episode_id}")
        self._pending[episode_id] = self._actions[episode_id]

    def act(self, observations: list[Observation]) -> list[list[int]]:
        # every action at the first call; a further call (the queue ran out without a STOP) stops
        return [self._pending.pop(o.episode_id, None) or [STOP] for o in observations]


def _replayed(line: str, where: str) -> tuple[str, list]:
    """(episode id, actions) of one line of a replay file; ValueError naming ``where`` (file and line)."""
    try:
        record = json.loads(line)
    except json.JSONDecodeError as err:
        raise ValueError(f"{where}: not JSON ({err.msg} at column {err.colno})") from None
    if not isinstance(record, dict) or "episode_id" not in record or not isinstance(record.get("actions"), list):
        raise ValueError(f'{where}: expected {{"episode_id": ..., "actions": [ids]}}, got {line.strip()[:80]}')
    return str(record["episode_id"]), record["actions"]


def expert(worker_index: int, device: str) -> ExpertPolicy:
    return ExpertPolicy()


def random_policy(worker_index: int, device: str, seed: int = 0, stop_probability: float = 0.02) -> RandomPolicy:
    return RandomPolicy(seed, stop_probability)


def perturbed(worker_index: int, device: str, **settings) -> PerturbedPolicy:
    return PerturbedPolicy(**settings)


def replay(worker_index: int, device: str, path: str) -> ReplayPolicy:
    return ReplayPolicy(path)
