"""Poses along a trajectory of primitive actions, and the inverse: the primitive action between two poses.

A replay gives the pose BEFORE every primitive action, so it is as long as the action list and the STOP's
pose is the final pose. Turning LEFT adds ``turn_deg`` to the yaw, RIGHT subtracts it; FORWARD moves
``forward_step`` metres along the heading unless logged locations say where the agent really went (sliding
along walls, climbing stairs); LOOK_UP adds ``tilt_deg`` to the sensors' pitch, LOOK_DOWN subtracts it, and
neither moves the body. Every episode starts level (Habitat resets the sensors' orientation), and the pitch is
not clamped (habitat-lab's look actions have no constraint).
"""
from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from dataforge.actions import FORWARD, LEFT, LOOK_DOWN, LOOK_UP, RIGHT, STOP
from dataforge.geometry import Pose, wrap_angle
from dataforge.trajectories.fields import FieldError

if TYPE_CHECKING:
    from dataforge.trajectories.episode import Episode

POSITION_TOL_M = 0.01
YAW_TOL_DEG = 1.0


def yaws_before(start_yaw: float, actions, turn_deg: float) -> np.ndarray:
    """(N,) yaw in radians (not wrapped) before each of the N ``actions``."""
    a = np.asarray(actions, dtype=np.int64)
    turn = math.radians(turn_deg)
    delta = np.where(a == LEFT, turn, np.where(a == RIGHT, -turn, 0.0))
    return start_yaw + np.concatenate([[0.0], np.cumsum(delta)[:-1]])


def pitches_before(actions, tilt_deg: float | None) -> np.ndarray:
    """(N,) sensor pitch in radians (not wrapped, positive up) before each of the N ``actions``, from level.
    Counted in whole tilts, so looks that cancel give exactly level. ``tilt_deg`` None: an action space without
    looks (all zeros)."""
    a = np.asarray(actions, dtype=np.int64)
    tilts = np.cumsum((a == LOOK_UP).astype(np.int64) - (a == LOOK_DOWN))
    return np.concatenate([[0], tilts[:-1]]) * math.radians(tilt_deg or 0.0)


def forwards_before(actions) -> np.ndarray:
    """(N,) number of FORWARD actions before each action: the index of the location logged before it."""
    is_forward = np.asarray(actions, dtype=np.int64) == FORWARD
    return np.concatenate([[0], np.cumsum(is_forward)[:-1]]).astype(np.int64)


def dead_reckon(start: Pose, actions, forward_step: float = 0.25, turn_deg: float = 15.0,
                tilt_deg: float | None = None) -> list[Pose]:
    """Poses before each action when every FORWARD moves exactly ``forward_step`` metres along the heading
    (no sliding, constant height)."""
    yaws = yaws_before(start.yaw, actions, turn_deg)
    positions = dead_reckoned_positions(start.position, actions, yaws, forward_step)
    return to_poses(positions, yaws, pitches_before(actions, tilt_deg))


def dead_reckoned_positions(start: np.ndarray, actions, yaws: np.ndarray, forward_step: float) -> np.ndarray:
    """(N, 3) positions before each of the N ``actions`` from ``start`` when every FORWARD moves exactly
    ``forward_step`` metres along the heading of the yaw before it (``yaws``: (N,) radians)."""
    a = np.asarray(actions, dtype=np.int64)
    steps = np.stack([-np.sin(yaws), np.zeros_like(yaws), -np.cos(yaws)], axis=1) * forward_step
    steps[a != FORWARD] = 0.0
    return start + np.concatenate([np.zeros((1, 3)), np.cumsum(steps, axis=0)[:-1]])


def replay(episode: Episode, forward_step: float | None = None, turn_deg: float | None = None) -> list[Pose]:
    """The pose before each primitive action of ``episode`` (``len == len(episode.actions)``): see
    ``replay_arrays``."""
    return to_poses(*replay_arrays(episode, forward_step, turn_deg))


def replay_arrays(episode: Episode, forward_step: float | None = None, turn_deg: float | None = None) \
        -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(N, 3) positions in metres, (N,) yaws and (N,) pitches in radians (neither wrapped) before each of the N
    primitive actions of ``episode``.

    Explicit ``episode.poses`` give the body (position and yaw) as they are. Otherwise positions come from the
    logged ``episode.locations`` when present, else from dead reckoning; yaws accumulate turns from the start
    yaw. Pitches always accumulate the episode's looks. ``forward_step`` (metres) and ``turn_deg`` default to
    the episode's own action space.
    """
    if episode.actions is None:
        raise ValueError(f"episode {episode.episode_id} has no actions to replay "
                         "(use follow_reference_path to generate them)")
    pitches = pitches_before(episode.actions, episode.tilt_step_deg)
    if episode.poses is not None:
        return (*pose_arrays(episode.poses), pitches)
    forward_step = episode.forward_step_m if forward_step is None else forward_step
    turn_deg = episode.turn_step_deg if turn_deg is None else turn_deg
    yaws = yaws_before(episode.start.yaw, episode.actions, turn_deg)
    if episode.locations is None:
        return dead_reckoned_positions(episode.start.position, episode.actions, yaws, forward_step), yaws, pitches
    return episode.locations[forwards_before(episode.actions)], yaws, pitches


def to_poses(positions: np.ndarray, yaws: np.ndarray, pitches: np.ndarray | None = None) -> list[Pose]:
    """Poses from (N, 3) positions, (N,) yaws and (N,) pitches (None: level)."""
    pitches = np.zeros(len(yaws)) if pitches is None else pitches
    return [Pose(p, y, q) for p, y, q in zip(positions, yaws.tolist(), pitches.tolist())]


def pose_arrays(poses) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) positions and (N,) yaws of a sequence of poses."""
    positions = np.array([p.position for p in poses], dtype=np.float64).reshape(-1, 3)
    return positions, np.array([p.yaw for p in poses], dtype=np.float64)


def transition_actions(positions: np.ndarray, yaws: np.ndarray, forward_step: float, turn_deg: float,
                       position_tol: float = POSITION_TOL_M, yaw_tol_deg: float = YAW_TOL_DEG) -> np.ndarray:
    """(N-1,) the primitive action that takes pose i to pose i+1, or -1 where none does.

    A turn keeps the position (within ``position_tol`` metres) and changes the yaw by ``turn_deg``
    (within ``yaw_tol_deg``); a forward keeps the yaw and moves at most twice ``forward_step``, possibly
    not at all (blocked by a wall). Body poses cannot show a look (it keeps the body where it is, as a
    blocked forward does), so looks are never inferred.
    """
    moved = np.linalg.norm(np.diff(positions, axis=0), axis=1)
    turned = np.degrees(wrap_angle(np.diff(yaws)))  # wrap_angle is plain arithmetic, so it takes arrays too
    still = moved <= position_tol
    kinds = np.full(len(moved), -1, dtype=np.int64)
    kinds[(np.abs(turned) <= yaw_tol_deg) & (moved <= 2.0 * forward_step)] = FORWARD
    kinds[(np.abs(turned - turn_deg) <= yaw_tol_deg) & still] = LEFT
    kinds[(np.abs(turned + turn_deg) <= yaw_tol_deg) & still] = RIGHT
    return kinds


def infer_actions(poses, forward_step: float = 0.25, turn_deg: float = 15.0) -> tuple[int, ...]:
    """Primitive actions explaining consecutive ``poses``, ending with STOP at the last pose
    (``len == len(poses)``). FieldError at ``poses[i]`` when pose i is not one primitive after pose i-1."""
    positions, yaws = pose_arrays(poses)
    kinds = transition_actions(positions, yaws, forward_step, turn_deg)
    bad = np.flatnonzero(kinds < 0)
    if bad.size:
        i = int(bad[0])
        raise FieldError(f"poses[{i + 1}]", transition_message(positions[i:i + 2], yaws[i:i + 2],
                                                                forward_step, turn_deg))
    return tuple(kinds.tolist()) + (STOP,)


def transition_message(positions: np.ndarray, yaws: np.ndarray, forward_step: float, turn_deg: float) -> str:
    moved = float(np.linalg.norm(positions[1] - positions[0]))
    turned = math.degrees(wrap_angle(float(yaws[1] - yaws[0])))
    return (f"moved {moved:.3f} m and turned {turned:.1f} degrees since the previous pose; one primitive "
            f"action either turns {turn_deg:g} degrees in place or moves up to {2 * forward_step:g} m "
            "without turning")
