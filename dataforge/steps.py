"""Step-wise training samples of an episode: one per merged action, the last one the stop."""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from dataforge.actions import MergedAction, future_labels, merge, merged_starts
from dataforge.errors import InputError
from dataforge.geometry import Pose
from dataforge.history import history_indices
from dataforge.recipe import ActionsConfig, HistoryConfig, Recipe
from dataforge.trajectories.episode import Episode
from dataforge.trajectories.replay import replay


@dataclass(frozen=True)
class StepSample:
    """One merged step of an episode.

    step: index of the merged step (0 .. num_steps-1). pose: the agent's pose when the step starts.
    action: the merged action taken now (``action.start`` is its first primitive index).
    labels: the ``future_actions`` merged actions from this step on, padded with stop; ``label.to_dict()``
        gives {kind, amount, unit, text}. For an episode's own actions ``labels[0] is action``; a recovery
        rollout's labels are the oracle's plan from the pose (``dataforge.recovery.recovery_step_samples``).
    history: indices of earlier merged steps to show, spread uniformly over ``0 .. step-1``.
    """

    episode_id: str
    step: int
    num_steps: int
    pose: Pose
    action: MergedAction
    labels: tuple[MergedAction, ...]
    history: tuple[int, ...]


def step_samples(episode: Episode, action_space: ActionsConfig | None = None,
                 future_actions: int = Recipe.future_actions, history_frames: int = HistoryConfig.frames,
                 history_policy: str = HistoryConfig.policy) -> list[StepSample]:
    """The samples of every merged step of ``episode`` (which needs actions; see follow_reference_path).

    ``action_space`` (``recipe.actions``) sets merging and wording (default: the episode's step sizes, the
    recipe's default merging and wording); its step sizes must be the episode's, or the labels would misstate
    distances and angles. Each sample has ``future_actions`` labels and up to ``history_frames`` history
    indices (defaults: the recipe's).
    """
    space = action_space or episode_action_space(episode)
    check_episode(episode, space)
    poses = replay(episode)
    merged = merge(episode.actions, space)
    return [StepSample(episode_id=episode.episode_id, step=t, num_steps=len(merged), pose=poses[action.start],
                       action=action, labels=tuple(future_labels(merged, t, future_actions, space)),
                       history=tuple(history_indices(t, history_frames, history_policy).tolist()))
            for t, action in enumerate(merged)]


def step_count(episode: Episode, action_space: ActionsConfig | None = None) -> int:
    """How many samples ``step_samples`` makes of ``episode``, after the same checks (the replay included),
    without making them (planning counts the steps of every episode)."""
    space = action_space or episode_action_space(episode)
    check_episode(episode, space)
    replay(episode)
    return len(merged_starts(episode.actions, space.max_merge)[1])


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
