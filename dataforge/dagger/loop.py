"""The closed loop: a worker's episodes driven at once by the user's policy mixed with the expert, as DAgger
and StreamVLN run it; each rollout becomes an Episode (source ``dagger``) with the expert's action at each pose,
and a row of closed-loop metrics.

At each decision of an episode (its policy's queue empty) the expert takes the next ``expert_actions``
primitives with probability beta = p^round (seeded per episode and round), otherwise the policy is asked; the
policy is called once for every episode of the batch that waits for it. The expert takes over for
``takeover_steps`` primitives after ``intervene_after`` policy actions in a row that differ from its own, and
when the policy calls STOP ``stop_far_m`` or more from the goal (the STOP is not taken). The agent moves with the
collision-aware motion (``Collider`` of the recovery package; sliding or not as ``dagger.agent.slide``). A
rollout ends with a STOP, or after ``max_steps`` actions (then a STOP at its last pose closes the Episode; it is
not a success).
"""
from __future__ import annotations

import dataclasses
import json
import os
import math
import queue
import threading
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from ..actions import FORWARD, STOP
from ..errors import PolicyError
from ..geometry import Camera, Pose, sensor_view
from ..policies import Observation, action_queue, observes, policy_factory
from ..recovery import Collider, Oracle, Rollout, rollout_rng
from ..trajectories.episode import Episode
from ..trajectories.replay import replay
from .metrics import METRIC_COLUMNS, closed_loop_metrics, path_length_m, without_repeats

SOURCE = "dagger"
_worker = {"index": 0}  # this process's worker index (set by the executor that starts it)
_policies: dict = {}
# A forked worker makes its own policy: the parent's call thread does not exist in the child (a call would wait
# on it for ever), and a model on a GPU does not survive a fork.
os.register_at_fork(after_in_child=_policies.clear)


def set_worker_index(index: int) -> None:
    _worker["index"] = int(index)


def beta(p: float, round_index: int) -> float:
    """The probability that the expert acts at a decision in DAgger round ``round_index``: p^round, and 0 for
    p = 0 (as StreamVLN: round 0 with p = 0 is the policy alone)."""
    return 0.0 if p == 0 else float(p) ** round_index


@dataclass
class RolloutResult:
    """One rollout: ``episode`` (source "dagger"), ``rollout`` the recovery-style Rollout whose ``labels`` are
    the expert's action at each pose (what classic DAgger labels it with), ``metrics`` its row of table
    rollouts, ``kept`` whether it passed the keep filters, ``interventions`` where the expert took over
    (indices of the actions it took instead)."""

    episode: Episode
    rollout: Rollout
    metrics: dict
    kept: bool
    interventions: tuple[int, ...]
    positions: np.ndarray        # (N, 3) the start, then the position after each action taken
    expert_acted: tuple[bool, ...]  # per action taken
    reference: np.ndarray        # (M, 3) the source episode's dense reference locations (nDTW's)


class _CallThread:
    """A daemon thread that runs one call at a time for a policy (one started per policy, not per call: starting
    a thread costs milliseconds on a busy machine), so that a call that hangs cannot keep the process up."""

    def __init__(self):
        self.calls: queue.SimpleQueue = queue.SimpleQueue()
        self.stuck = False  # a call outlived its time limit: the thread is lost to it
        threading.Thread(target=self._serve, name="dataforge-policy", daemon=True).start()

    def _serve(self):
        while True:
            function, argument, answer, finished = self.calls.get()
            try:
                answer["value"] = function(argument)
            except BaseException as err:  # noqa: BLE001 - reported as the policy's error
                answer["error"] = err
            finally:
                finished.set()

    def run(self, function, argument, timeout_s: float) -> dict:
        """``{"value": ...}`` or ``{"error": exception}``; ``{}`` when the call took more than ``timeout_s``."""
        answer: dict = {}
        finished = threading.Event()
        self.calls.put((function, argument, answer, finished))
        if not finished.wait(timeout_s):
            self.stuck = True
            return {}
        return answer


class PolicyCall:
    """Calls a policy's methods with a time limit, turning any failure into a PolicyError naming the policy
    and the episode. Calls run in the policy's daemon thread (``_CallThread``)."""

    def __init__(self, policy, name: str, timeout_s: float, source: str = "", thread: _CallThread | None = None):
        self.policy, self.name, self.timeout_s, self.source = policy, name, float(timeout_s), source
        self.thread = thread if thread is not None and not thread.stuck else _CallThread()
        self.calls = 0
        self.observations = 0

    def error(self, episode_ids: list[str], message: str) -> PolicyError:
        which = f"episode {episode_ids[0]}" if len(episode_ids) == 1 else f"episodes {', '.join(episode_ids)}"
        return PolicyError(self.source, "dagger.policy", f"policy {self.name!r} on {which}: {message}",
                           episode_ids[0] if len(episode_ids) == 1 else None)

    def __call__(self, method: str, argument, episode_ids: list[str]):
        answer = self.thread.run(getattr(self.policy, method), argument, self.timeout_s)
        if not answer:
            raise self.error(episode_ids, f"{method}() gave no answer within {self.timeout_s:g} s "
                                          "(dagger.policy_timeout_s)")
        if "error" in answer:
            err = answer["error"]
            raise self.error(episode_ids, f"{method}() raised {type(err).__name__}: {' '.join(str(err).split())}")
        return answer["value"]

    def act(self, observations: list[Observation]) -> list[list[int]]:
        ids = [o.episode_id for o in observations]
        answer = self("act", observations, ids)
        self.calls += 1
        self.observations += len(observations)
        try:
            entries = list(answer)
        except TypeError:
            raise self.error(ids, f"act() returned {type(answer).__name__}, not a list of actions") from None
        if len(entries) != len(observations):
            raise self.error(ids, f"act() returned {len(entries)} actions for {len(observations)} observations")
        queues = []
        for episode_id, entry in zip(ids, entries):
            try:
                queues.append(action_queue(entry))
            except ValueError as err:
                raise self.error([episode_id], f"act() {err}") from None
        return queues


def worker_policy(config, source: str = "") -> PolicyCall:
    """This worker process's policy of ``config`` (a recipe's ``dagger`` section), made once per process by
    ``factory(worker_index, device, **policy_settings)``."""
    key = json.dumps([config.policy, config.policy_settings, config.device], sort_keys=True)
    if key not in _policies:
        factory = policy_factory(config.policy)
        try:
            policy = factory(_worker["index"], config.device, **config.policy_settings)
        except Exception as err:  # noqa: BLE001 - the user's factory: one line naming it
            raise PolicyError(source, "dagger.policy", f"policy {config.policy!r} did not start with "
                                                        f"dagger.policy_settings {config.policy_settings}: "
                                                        f"{type(err).__name__}: {' '.join(str(err).split())}") from None
        try:
            observes(policy)
        except ValueError as err:
            raise PolicyError(source, "dagger.policy", f"policy {config.policy!r} {err}") from None
        _policies.clear()  # one policy held per worker
        _policies[key] = (policy, None)
    policy, thread = _policies[key]
    call = PolicyCall(policy, config.policy, config.policy_timeout_s, source, thread)
    _policies[key] = (policy, call.thread)
    return call


class Eyes:
    """The agent's camera: RGB (uint8) and z-depth (metres) of poses, with a recipe's camera settings."""

    def __init__(self, renderer, camera_config):
        self.renderer = renderer
        self.camera = Camera(camera_config.width, camera_config.height, camera_config.hfov_deg)
        self.sensor_height = camera_config.sensor_height_m
        self.mount_pitch = math.radians(camera_config.pitch_deg)

    def look(self, poses: list[Pose]) -> tuple[np.ndarray, np.ndarray]:
        """(N, H, W, 3) uint8 RGB and (N, H, W) float32 depth of ``poses``, rendered in one call."""
        return self.renderer.render([sensor_view(p, self.camera, self.sensor_height, self.mount_pitch)
                                     for p in poses])


@dataclass
class _Walk:
    """One episode's rollout in progress."""

    episode: Episode
    oracle: Oracle
    rng: np.random.Generator
    pose: Pose
    progress: int = 0                                # the expert's progress (Oracle.act)
    label: int = STOP                                # the expert's action at ``pose``
    poses: list = field(default_factory=list)
    actions: list = field(default_factory=list)
    labels: list = field(default_factory=list)
    progresses: list = field(default_factory=list)
    actors: list = field(default_factory=list)       # "expert" or "policy", per action
    positions: list = field(default_factory=list)    # the start, then the position after each action
    frames: list = field(default_factory=list)       # RGB per step, when the policy observes frames
    queue: list = field(default_factory=list)        # the policy's queued actions
    expert_left: int = 0                             # primitives the expert still takes (a beta draw)
    takeover_left: int = 0                           # primitives the expert still takes (an intervention)
    disagreements: int = 0                           # policy actions in a row unlike the expert's
    interventions: list = field(default_factory=list)
    collisions: int = 0
    stopped: bool = False
    done: bool = False


def run_rollouts(episodes: list[Episode], scene, eyes: Eyes | None, config, policy: PolicyCall,
                 distances: Callable[[Episode, np.ndarray], np.ndarray]) -> list[RolloutResult]:
    """Roll out ``episodes`` (of one scene) at once under ``config`` (a recipe's ``dagger`` section) with
    ``policy``; ``eyes`` renders what the policy observes (None when it observes no image); ``distances
    (episode, points (N, 3))`` gives the geodesic metres from each point to the episode's goal."""
    collider = Collider(scene, config.agent)
    chance = beta(config.p, config.round)
    walks = []
    for episode in episodes:
        policy("reset", episode, [str(episode.episode_id)])
        walks.append(_Walk(episode, Oracle(episode, collider, config.stop_radius_m),
                           rollout_rng(config.seed, str(episode.episode_id), config.round), episode.start,
                           positions=[np.asarray(episode.start.position, dtype=np.float64)]))
    wanted = observes(policy.policy)
    while True:
        active = [w for w in walks if not w.done]
        if not active:
            break
        for walk in active:
            walk.progresses.append(walk.progress)
            walk.label, walk.progress = walk.oracle.act(walk.pose, walk.progress)
        asking = [w for w in active if _policy_decides(w, config, chance)]
        if "frames" in wanted and eyes is not None:
            rgb, depth = eyes.look([w.pose for w in active])
            seen = {id(w): (rgb[i], depth[i]) for i, w in enumerate(active)}
        elif asking and wanted & {"rgb", "depth"} and eyes is not None:
            rgb, depth = eyes.look([w.pose for w in asking])
            seen = {id(w): (rgb[i], depth[i]) for i, w in enumerate(asking)}
        else:
            seen = {}
        if asking:
            answers = policy.act([_observation(w, seen.get(id(w)), wanted) for w in asking])
            for walk, answer in zip(asking, answers):
                walk.queue = answer
        for walk in active:
            if id(walk) in seen and "frames" in wanted:
                walk.frames.append(seen[id(walk)][0])
            _take(walk, _choose(walk, config, distances), config)
    return [_result(w, config, distances) for w in walks]


def _policy_decides(walk: _Walk, config, chance: float) -> bool:
    """Whether the policy is asked now: no queued action, and neither an intervention nor a beta draw gives
    the step to the expert (a draw happens only at a decision)."""
    if walk.queue or walk.takeover_left or walk.expert_left:
        return False
    if walk.rng.random() < chance:
        walk.expert_left = config.expert_actions
        return False
    return True


def _observation(walk: _Walk, seen, wanted: frozenset[str]) -> Observation:
    episode = walk.episode
    tokens = episode.extra.get("instruction_tokens") or ()
    rgb, depth = seen if seen is not None else (None, None)
    return Observation(str(episode.episode_id), len(walk.actions), walk.pose, episode.instruction,
                       tuple(tokens), walk.label,
                       rgb=rgb if "rgb" in wanted else None, depth=depth if "depth" in wanted else None,
                       frames=tuple(walk.frames) if "frames" in wanted else ())


def _choose(walk: _Walk, config, distances) -> tuple[int, str]:
    """The action taken now and who takes it, after the intervention rules."""
    if walk.takeover_left or walk.expert_left:
        return walk.label, "expert"
    action = walk.queue.pop(0)
    walk.disagreements = walk.disagreements + 1 if action != walk.label else 0
    far_stop = (action == STOP and config.stop_far_m is not None
                and float(distances(walk.episode, walk.pose.position[None])[0]) >= config.stop_far_m)
    if far_stop or (config.intervene_after is not None and walk.disagreements >= config.intervene_after):
        walk.interventions.append(len(walk.actions))
        walk.queue, walk.disagreements, walk.takeover_left = [], 0, config.takeover_steps
        return walk.label, "expert"
    return action, "policy"


def _take(walk: _Walk, choice: tuple[int, str], config) -> None:
    """Record the pose and take ``choice`` (action, who), with the collision-aware motion."""
    action, actor = choice
    if actor == "expert":
        if walk.takeover_left:
            walk.takeover_left -= 1
        else:
            walk.expert_left -= 1
    walk.poses.append(walk.pose)
    walk.actions.append(action)
    walk.labels.append(walk.label)
    walk.actors.append(actor)
    if action == STOP:
        walk.stopped = walk.done = True
        walk.positions.append(walk.positions[-1])
        return
    before = walk.pose
    walk.pose = walk.oracle.step(walk.pose, action)
    walk.positions.append(np.asarray(walk.pose.position, dtype=np.float64))
    if action == FORWARD:
        moved = np.hypot(*(walk.pose.position - before.position)[[0, 2]])
        walk.collisions += int(moved < walk.oracle.forward_step - 1e-6)
    if len(walk.actions) >= config.max_steps:
        walk.done = True


def _result(walk: _Walk, config, distances) -> RolloutResult:
    episode = walk.episode
    poses, actions, labels, progresses = list(walk.poses), list(walk.actions), list(walk.labels), \
        list(walk.progresses)
    after = walk.progress  # the expert's progress after deciding at the last pose
    if not walk.stopped:  # out of steps: a STOP at the last pose closes the Episode (not an action taken)
        progresses.append(walk.progress)
        label, after = walk.oracle.act(walk.pose, walk.progress)
        poses.append(walk.pose)
        actions.append(STOP)
        labels.append(label)
    progresses.append(after)
    positions = np.stack(walk.positions)
    reference = reference_locations(episode)
    metrics = closed_loop_metrics(positions, *_goal_distances(episode, positions, distances,
                                                              config.success_distance_m),
                                  reference, walk.stopped, config.success_distance_m)
    reference_length = path_length_m(reference)
    kept = ((config.keep_within_m is None or metrics["distance_to_goal"] < config.keep_within_m)
            and (config.max_path_ratio is None or metrics["path_length"] <= config.max_path_ratio * reference_length))
    rollout_id = f"{episode.episode_id}-d{config.round}"
    rollout_episode = dataclasses.replace(
        episode, episode_id=rollout_id, actions=tuple(actions), poses=tuple(poses), locations=None, source=SOURCE,
        extra={**episode.extra, "dagger_of": str(episode.episode_id), "round": config.round,
               "policy": config.policy})
    rollout = Rollout(rollout_episode, tuple(labels), tuple(progresses),
                      tuple(None if actor == "expert" else "policy" for actor in walk.actors)
                      + ((None,) if not walk.stopped else ()), walk.oracle)
    expert_steps = sum(actor == "expert" for actor in walk.actors)
    metrics.update(collisions=walk.collisions, interventions=len(walk.interventions), expert_steps=expert_steps,
                   policy_steps=len(walk.actors) - expert_steps, stopped=walk.stopped)
    return RolloutResult(rollout_episode, rollout, metrics, kept, tuple(walk.interventions), positions,
                         tuple(actor == "expert" for actor in walk.actors), reference)


def rollout_row(result: RolloutResult, config) -> dict:
    """The row of table rollouts (``metrics.rollout_features``) of ``result``, rolled out under ``config``."""
    episode = result.episode
    return {"sample_id": f"{episode.split}/{episode.episode_id}", "split": episode.split,
            "scene_id": episode.scene_id, "episode_id": str(episode.episode_id),
            "source_episode_id": str(episode.extra["dagger_of"]), "round": config.round, "policy": config.policy,
            "beta": beta(config.p, config.round), "kept": result.kept, "stopped": result.metrics["stopped"],
            **{name: result.metrics[name] for name in METRIC_COLUMNS},
            "path": result.positions.reshape(-1).tolist(), "expert_acted": list(result.expert_acted),
            "intervention_steps": list(result.interventions),
            "reference": result.reference.reshape(-1).tolist(),
            "goal": np.asarray(episode.goal, dtype=np.float64).tolist()}


def _goal_distances(episode: Episode, positions: np.ndarray, distances, success_distance_m: float) \
        -> tuple[float, float, float]:
    """Geodesic metres to the goal from the start, the last position and the nearest visited one. Only the
    positions less than ``success_distance_m`` from the goal in a straight line can be nearer than that along
    the floor, so only those are measured for the nearest (oracle success needs no more)."""
    unique = without_repeats(positions)
    straight = np.linalg.norm(unique - np.asarray(episode.goal), axis=1)
    near = unique[straight < success_distance_m]
    ends = np.asarray(distances(episode, np.concatenate([positions[[0, -1]], near])), dtype=np.float64)
    nearest = float(ends[1:].min())  # the last position counts, near or not
    return float(ends[0]), float(ends[1]), min(nearest, float(ends[0]))


def reference_locations(episode: Episode) -> np.ndarray:
    """(M, 3) the reference path's dense locations that nDTW compares with: the ground truth's logged
    ``locations`` (VLN-CE's gt ``locations``), else the positions its actions pass through, else its reference
    path's waypoints."""
    if episode.locations is not None and len(episode.locations):
        return np.asarray(episode.locations)
    if episode.actions is not None:
        return without_repeats(np.stack([pose.position for pose in replay(episode)]))
    return np.asarray(episode.reference_path)
