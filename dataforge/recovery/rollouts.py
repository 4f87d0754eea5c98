"""DAgger-style recovery data: rollouts of a perturbed expert, every step labelled with the expert's action.

At each step not already inside a deviation, the rollout starts one with probability ``beta`` (otherwise it
takes the oracle's action). A deviation lasts 1 to ``max_burst`` steps and is one of:

- ``wrong_turn``: turns the wrong way (against the oracle's turn, or to a random side when it goes forward
  or stops);
- ``skipped_turn``: where the oracle turns, goes forward instead (while it still turns);
- ``extra_forward``: where the oracle goes forward or stops, keeps going forward until it has taken that many
  forward steps past the end of the oracle's forward run (overshooting a corner or the goal).

The kind is drawn among the configured kinds that apply at that step. The agent moves with the
collision-aware motion, its actual poses are recorded, and each pose is labelled with the oracle's action
there. A rollout ends when it takes the oracle's STOP at the goal; one that runs out of steps or whose oracle
finds no way on is dropped and counted. Everything is deterministic from (seed, episode id, rollout index).
"""
from __future__ import annotations

import dataclasses
import hashlib
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from dataforge.actions import FORWARD, LEFT, RIGHT, STOP, future_labels, merge
from dataforge.errors import InputError
from dataforge.geometry import Pose
from dataforge.recipe import ActionsConfig, HistoryConfig, Recipe, RecoveryConfig
from dataforge.recovery.motion import Collider
from dataforge.recovery.oracle import Oracle
from dataforge.scenes import Scene
from dataforge.steps import StepSample, episode_action_space, step_samples
from dataforge.trajectories.episode import Episode

TURNS = (LEFT, RIGHT)


@dataclass(frozen=True, eq=False)
class Rollout:
    """One recovery rollout.

    episode: the rollout as an Episode (source "recovery", episode_id "<episode_id>-r<k>"): ``poses`` are the
        recorded poses before each primitive (the last is where it stopped), ``actions`` the primitives taken.
    labels: the oracle's primitive at each pose (``len == len(episode.actions)``, the last is STOP).
    progress: the oracle's progress along the path at each pose, before it decides there (its label); a
        closed-loop (dagger) rollout adds one, its progress after deciding at the last pose.
    deviations: the deviation kind in progress at each primitive, None where there was none.
    oracle: the episode's expert, bound to the scene, for planning labels from the recorded poses.
    """

    episode: Episode
    labels: tuple[int, ...]
    progress: tuple[int, ...]
    deviations: tuple[str | None, ...]
    oracle: Oracle = field(repr=False)


@dataclass
class RecoveryStats:
    """Counts over recovery rollouts; add them up across episodes with ``+``.

    dropped maps a reason ("max_steps": no STOP in time, "no_route": the oracle found no way on, or the
    body cannot follow the path at all) to a count; no_route_at says, for each episode whose path the body
    cannot follow, where (one line each). steps and deviation_steps (primitives whose action differs from
    the label) count kept rollouts only.
    """

    episodes: int = 0
    attempted: int = 0
    kept: int = 0
    dropped: Counter = field(default_factory=Counter)
    steps: int = 0
    deviation_steps: int = 0
    no_route_at: list = field(default_factory=list)

    def __add__(self, other: RecoveryStats) -> RecoveryStats:
        return RecoveryStats(self.episodes + other.episodes, self.attempted + other.attempted,
                             self.kept + other.kept, self.dropped + other.dropped, self.steps + other.steps,
                             self.deviation_steps + other.deviation_steps, self.no_route_at + other.no_route_at)

    def to_dict(self) -> dict:
        """Plain JSON-able counts."""
        counts = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        return {**counts, "dropped": dict(sorted(self.dropped.items()))}


def recovery_rollouts(episode: Episode, scene: Scene,
                      config: RecoveryConfig = RecoveryConfig()) -> tuple[list[Rollout], RecoveryStats]:
    """``config.rollouts`` perturbed rollouts of ``episode`` in ``scene``, the dropped ones left out, and
    their counts. Step sizes are the episode's; the collision structure is built once per scene."""
    if episode.goal is None:
        raise InputError("", f"episode {episode.episode_id}.goals", "no goal or reference path to recover toward")
    oracle = Oracle(episode, Collider(scene, config.agent), config.stop_radius_m)
    rollouts, stats = [], RecoveryStats(episodes=1)
    blocked = oracle.unreachable(episode.start.position)
    if blocked is not None:  # no rollout can reach the goal: say where instead of walking max_steps each
        stats.attempted = config.rollouts
        stats.dropped["no_route"] = config.rollouts
        stats.no_route_at.append(f"episode {episode.episode_id}: {blocked}")
        return rollouts, stats
    for index in range(config.rollouts):
        stats.attempted += 1
        rng = rollout_rng(config.seed, episode.episode_id, index)
        walked, reason = perturbed_walk(oracle, episode.start, config, rng)
        if reason is not None:
            stats.dropped[reason] += 1
            continue
        poses, actions, labels, progress, kinds = walked
        stats.kept += 1
        stats.steps += len(actions)
        stats.deviation_steps += sum(a != b for a, b in zip(actions, labels))
        rollout_episode = dataclasses.replace(
            episode, episode_id=f"{episode.episode_id}-r{index}", actions=tuple(actions), poses=tuple(poses),
            locations=None, source="recovery",
            extra={**episode.extra, "recovery_of": episode.episode_id, "rollout": index})
        rollouts.append(Rollout(rollout_episode, tuple(labels), tuple(progress), tuple(kinds), oracle))
    return rollouts, stats


def recovery_step_samples(rollout: Rollout, action_space: ActionsConfig | None = None,
                          future_actions: int = Recipe.future_actions, history_frames: int = HistoryConfig.frames,
                          history_policy: str = HistoryConfig.policy, rows: str = "merged",
                          history_source: str = HistoryConfig.source) -> list[StepSample]:
    """The step samples of ``rollout``, as ``steps.step_samples`` makes them from the primitives actually
    taken (merged steps or every frame, poses, history), but labelled by the oracle: each sample's ``labels`` are the first
    ``future_actions`` merged actions of the oracle's own plan from the sample's pose (no perturbation),
    padded with stop. So ``labels[0]`` is what the expert would do, and ``action`` what the agent did."""
    episode = rollout.episode
    space = action_space or episode_action_space(episode)
    samples = step_samples(episode, space, future_actions, history_frames, history_policy, rows, history_source)
    plans = OraclePlans(rollout, future_actions * space.max_merge + 1)  # surely completes future_actions steps
    return [dataclasses.replace(sample, labels=tuple(future_labels(merge(plans(sample.frame), space), 0,
                                                                   future_actions, space)))
            for sample in samples]


class OraclePlans:
    """The oracle's own next ``length`` primitives (fewer when it stops) from each recorded pose of
    ``rollout``, as ``rollout.oracle.plan`` gives them from there. While the agent took the oracle's action the
    plan is what the agent did (the motion is deterministic); from the agent's next deviation on, the oracle
    plans from the pose it would have reached itself, once per deviation."""

    def __init__(self, rollout: Rollout, length: int):
        self.rollout, self.length = rollout, length
        self._branches: dict[int, list[int]] = {}

    def __call__(self, index: int) -> list[int]:
        """The plan from the pose before primitive ``index``."""
        episode, labels = self.rollout.episode, self.rollout.labels
        plan: list[int] = []
        for j in range(index, len(episode.actions)):
            plan.append(labels[j])
            if labels[j] == STOP or len(plan) == self.length:
                return plan
            if episode.actions[j] != labels[j]:
                return plan + self._branch(j)[:self.length - len(plan)]
        return plan

    def _branch(self, j: int) -> list[int]:
        """The oracle's plan after taking its own action at deviation ``j`` (its progress after deciding at j
        is the rollout's at j + 1)."""
        if j not in self._branches:
            oracle = self.rollout.oracle
            self._branches[j] = oracle.plan(oracle.step(self.rollout.episode.poses[j], self.rollout.labels[j]),
                                            self.rollout.progress[j + 1], self.length - 1)
        return self._branches[j]


def perturbed_walk(oracle: Oracle, start: Pose, config: RecoveryConfig, rng: np.random.Generator):
    """One perturbed rollout from ``start``: ((poses, actions, labels, progress, kinds), None), or
    (None, reason) when it is dropped."""
    poses, actions, labels, progress, kinds = [], [], [], [], []
    pose, burst, now = start, None, 0
    while len(actions) < config.max_steps:
        progress.append(now)
        label, now = oracle.act(pose, now)
        action, kind, burst = deviate(burst, label, config, rng)
        poses.append(pose)
        actions.append(action)
        labels.append(label)
        kinds.append(kind)
        if action == STOP:
            at_goal = np.linalg.norm(pose.position - oracle.goal) <= oracle.stop_radius_m
            return ((poses, actions, labels, progress, kinds), None) if at_goal else (None, "no_route")
        pose = oracle.step(pose, action)
    return None, "max_steps"


def deviate(burst: Deviation | None, label: int, config: RecoveryConfig, rng: np.random.Generator) \
        -> tuple[int, str | None, Deviation | None]:
    """One step of a perturbed expert whose action here is ``label``, inside the deviation ``burst`` (None:
    none in progress): ``(action taken, deviation kind or None, the deviation after this step)``. Outside a
    deviation one starts with probability ``config.beta``."""
    if burst is not None and not burst.goes_on(label):
        burst = None
    if burst is None and rng.random() < config.beta:
        burst = Deviation.start(label, config, rng)
    if burst is None:
        return label, None, None
    return burst.action, burst.kind, burst.advance(label)


@dataclass(frozen=True)
class Deviation:
    """A deviation in progress: its ``kind``, the primitive ``action`` it takes, the steps ``left``."""

    kind: str
    action: int
    left: int

    @classmethod
    def start(cls, label: int, config: RecoveryConfig, rng: np.random.Generator) -> Deviation | None:
        """A deviation of a kind that applies where the oracle's action is ``label``; None if none does."""
        kinds = [kind for kind in config.deviations if label in APPLIES_AT[kind]]
        if not kinds:
            return None
        kind = kinds[int(rng.integers(len(kinds)))]
        length = int(rng.integers(1, config.max_burst + 1))
        if kind != "wrong_turn":
            return cls(kind, FORWARD, length)
        if label in TURNS:
            return cls(kind, RIGHT if label == LEFT else LEFT, length)
        return cls(kind, TURNS[int(rng.integers(2))], length)

    def goes_on(self, label: int) -> bool:
        """Whether the deviation continues where the oracle's action is ``label``: a skipped turn only while
        the oracle still turns."""
        return self.kind != "skipped_turn" or label in TURNS

    def advance(self, label: int) -> Deviation | None:
        """The deviation after a step where the oracle said ``label``; None when it is over. An extra forward
        only counts the steps past the oracle's forward run."""
        left = self.left - (0 if self.kind == "extra_forward" and label == FORWARD else 1)
        return dataclasses.replace(self, left=left) if left > 0 else None


APPLIES_AT = {"wrong_turn": (STOP, FORWARD, LEFT, RIGHT), "skipped_turn": TURNS, "extra_forward": (FORWARD, STOP)}


def rollout_rng(seed: int, episode_id: str, index: int) -> np.random.Generator:
    """The generator of rollout ``index`` of ``episode_id``: seeded from a SHA-256 of the three, so it is the
    same in every process and Python version."""
    digest = hashlib.sha256(f"{seed}/{episode_id}/{index}".encode("utf-8")).digest()
    return np.random.default_rng(int.from_bytes(digest[:16], "little"))
