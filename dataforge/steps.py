"""Step-wise training samples of an episode: one per merged action (the last one the stop), or one per
primitive action.

An episode's *frames* are its observations after every primitive action: frame 0 is the start pose, frame f
the pose after the first f primitives (``replay(episode)[f]``), the last one the pose where the agent stops
(the STOP does not move it, so it makes no frame): ``len(actions)`` frames. Merged step t is seen at frame
``merged[t].start``. ``rows`` "merged" gives a sample at each merged step, "primitive" one at every frame
(labelled with the merged plan of the primitives left from that pose); ``history_source`` "merged" spreads
the history over the merged steps before the sample, "primitive" over all the frames before it.
"""
from __future__ import annotations

import bisect
import dataclasses
from dataclasses import dataclass

from dataforge.actions import MergedAction, future_labels, merge, merged_starts
from dataforge.errors import InputError
from dataforge.geometry import Pose
from dataforge.history import history_indices
from dataforge.recipe import ActionsConfig, HistoryConfig, Recipe
from dataforge.trajectories.episode import Episode
from dataforge.trajectories.replay import replay, replay_arrays

GRANULARITIES = ("merged", "primitive")


@dataclass(frozen=True)
class StepSample:
    """One sample of an episode: at a merged step, or at any frame (``rows="primitive"``).

    step: the merged step the pose belongs to (0 .. num_steps-1; at frame f the step whose primitives
        include primitive f). frame: the pose's index among the episode's frames (the primitives before it).
    pose: the agent's pose at ``frame``. action: the merged action taken now, ``action.start == frame``.
    labels: the ``future_actions`` merged actions from this pose on, padded with stop; ``label.to_dict()``
        gives {kind, amount, unit, text}. For an episode's own actions ``labels[0] is action`` (at a merged
        step the episode's own merged steps, elsewhere the merged plan of the primitives left); a recovery
        rollout's labels are the oracle's plan from the pose (``dataforge.recovery.recovery_step_samples``).
    history: indices to show, spread uniformly over what came before: merged steps ``0 .. s-1`` where s is
        the number of merged steps started before ``frame`` (history source "merged"; s = step at a merged
        step), or frames ``0 .. frame-1`` (source "primitive").
    next_frame: the frame after ``action`` (a stop's is its own: the agent does not move).
    at_merged_step: whether the pose is where merged step ``step`` starts.
    """

    episode_id: str
    step: int
    num_steps: int
    pose: Pose
    action: MergedAction
    labels: tuple[MergedAction, ...]
    history: tuple[int, ...]
    frame: int
    next_frame: int
    at_merged_step: bool


def step_samples(episode: Episode, action_space: ActionsConfig | None = None,
                 future_actions: int = Recipe.future_actions, history_frames: int = HistoryConfig.frames,
                 history_policy: str = HistoryConfig.policy, rows: str = "merged",
                 history_source: str = HistoryConfig.source) -> list[StepSample]:
    """The samples of ``episode`` (which needs actions; see follow_reference_path): one per merged step
    (``rows="merged"``) or one per frame (``rows="primitive"``), with history from merged steps or frames
    (``history_source``; see the module docstring).

    ``action_space`` (``recipe.actions``) sets merging and wording (default: the episode's step sizes, the
    recipe's default merging and wording); its step sizes must be the episode's, or the labels would misstate
    distances and angles. Each sample has ``future_actions`` labels and up to ``history_frames`` history
    indices (defaults: the recipe's).
    """
    for name, given in (("rows", rows), ("history_source", history_source)):
        if given not in GRANULARITIES:
            raise ValueError(f"unknown {name} {given!r} (expected one of {GRANULARITIES})")
    space = action_space or episode_action_space(episode)
    check_episode(episode, space)
    poses = replay(episode)
    merged = merge(episode.actions, space)
    starts = [action.start for action in merged]
    frames = starts if rows == "merged" else range(len(episode.actions))
    samples = []
    step_of = frame_step_indices(episode.actions, space)
    for frame in frames:
        step = step_of[frame]
        plan = merged[step:] if starts[step] == frame else plan_from(episode.actions, frame, space)
        before = frame if history_source == "primitive" else bisect.bisect_left(starts, frame)
        action = plan[0]
        samples.append(StepSample(
            episode_id=episode.episode_id, step=step, num_steps=len(merged), pose=poses[frame], action=action,
            labels=tuple(future_labels(plan, 0, future_actions, space)),
            history=tuple(history_indices(before, history_frames, history_policy).tolist()), frame=frame,
            next_frame=frame if action.kind == "stop" else frame + action.count,
            at_merged_step=starts[step] == frame))
    return samples


def frame_step_indices(actions, space: ActionsConfig) -> list[int]:
    """The merged step of each frame of an episode with primitive ``actions``: frame f belongs to the step whose
    primitives include primitive f (the last frame, where the agent stops, to the stop step)."""
    starts = [action.start for action in merge(actions, space)]
    return [bisect.bisect_right(starts, f) - 1 for f in range(len(actions))]


def plan_from(actions, frame: int, space: ActionsConfig) -> list[MergedAction]:
    """The merged steps of the primitives ``actions[frame:]`` left from frame ``frame`` (``start`` counted
    from the episode's first primitive). At a merged step's frame it is the episode's own merged steps from
    there: runs are cut from their first primitive."""
    return [dataclasses.replace(a, start=a.start + frame) for a in merge(list(actions)[frame:], space)]


def step_count(episode: Episode, action_space: ActionsConfig | None = None, rows: str = "merged") -> int:
    """How many samples ``step_samples`` makes of ``episode`` with ``rows``, after the same checks (the replay
    included), without making them (planning counts the steps of every episode)."""
    if rows not in GRANULARITIES:
        raise ValueError(f"unknown rows {rows!r} (expected one of {GRANULARITIES})")
    space = action_space or episode_action_space(episode)
    check_episode(episode, space)
    replay_arrays(episode)
    return len(merged_starts(episode.actions, space.max_merge)[1]) if rows == "merged" else len(episode.actions)


def check_episode(episode: Episode, space: ActionsConfig) -> None:
    """InputError unless ``episode`` has actions recorded in ``space``'s step sizes."""
    check_space(episode, space)
    if episode.actions is None:
        raise InputError("", f"episode {episode.episode_id}.actions",
                         "missing: no ground truth; generate actions with follow_reference_path")


def episode_action_space(episode: Episode) -> ActionsConfig:
    """The default actions settings with ``episode``'s own step sizes."""
    return dataclasses.replace(ActionsConfig(), forward_step_m=episode.forward_step_m,
                               turn_step_deg=episode.turn_step_deg, tilt_step_deg=episode.tilt_step_deg)


def check_space(episode: Episode, space: ActionsConfig) -> None:
    """InputError unless ``space`` has the step sizes ``episode`` was recorded with (one recorded in an action
    space without looks, ``tilt_step_deg`` None, fits a space with any tilt step)."""
    sizes = [("forward_step_m", episode.forward_step_m), ("turn_step_deg", episode.turn_step_deg)]
    if episode.tilt_step_deg is not None:
        sizes.append(("tilt_step_deg", episode.tilt_step_deg))
    for name, recorded in sizes:
        used = getattr(space, name)
        if used is None or abs(used - recorded) > 1e-9:
            raise InputError("", f"actions.{name}", f"is {'none' if used is None else format(used, 'g')} but "
                                                    f"episode {episode.episode_id} was recorded with {recorded:g}")
