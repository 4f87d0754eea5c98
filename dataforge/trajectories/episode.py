"""One VLN episode: a scene, an instruction, a start pose, goals, and optionally the actions that follow it."""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import PurePosixPath

import numpy as np

from dataforge.actions import FORWARD, KINDS, LOOKS, PRIMITIVES, STOP
from dataforge.geometry import Pose, wrap_angle
from dataforge.trajectories.fields import FieldError
from dataforge.trajectories.replay import (POSITION_TOL_M, YAW_TOL_DEG, pose_arrays, transition_actions,
                                           transition_message)


def no_points() -> np.ndarray:
    return np.zeros((0, 3))


@dataclass(frozen=True, eq=False)
class Episode:
    """An instruction-following episode in the Habitat frame (metres, Y up).

    goals: (G, 3) float64 goal positions (G may be 0), reached within ``goal_radius`` metres.
    reference_path: (P, 3) float64 waypoints from the start to the goal (P may be 0).
    actions: primitive action ids (0 stop, 1 forward, 2 left, 3 right, 4 look up, 5 look down; looks only with
        a ``tilt_step_deg``) ending with the one STOP, or None.
    locations: (F + 1, 3) float64 positions logged at the start and after each of the F forwards
        (R2R-CE / RxR-CE ground truth), or None.
    poses: explicit body pose (level: the sensors' pitch comes from the looks) before each action
        (``len == len(actions)``), or None.
    forward_step_m, turn_step_deg, tilt_step_deg: the primitive action space ``actions`` were recorded in
        (``tilt_step_deg`` None: one without LOOK_UP / LOOK_DOWN, as R2R-CE's).
    source: where the actions come from ("oracle" ground truth, "follower", "jsonl", ...).
    extra: dataset-specific metadata (RxR language, instruction_id, annotator_id, ...).

    Arrays are read-only. Construction checks that actions, locations and poses agree (FieldError).
    """

    episode_id: str
    trajectory_id: str
    scene_id: str
    split: str
    instruction: str
    start: Pose
    goals: np.ndarray = field(default_factory=no_points)
    goal_radius: float = 3.0
    reference_path: np.ndarray = field(default_factory=no_points)
    actions: tuple[int, ...] | None = None
    locations: np.ndarray | None = None
    poses: tuple[Pose, ...] | None = None
    forward_step_m: float = 0.25
    turn_step_deg: float = 15.0
    tilt_step_deg: float | None = None
    source: str = "oracle"
    extra: dict = field(default_factory=dict)

    def __post_init__(self):
        object.__setattr__(self, "goals", read_only_points(self.goals))
        object.__setattr__(self, "reference_path", read_only_points(self.reference_path))
        if self.locations is not None:
            object.__setattr__(self, "locations", read_only_points(self.locations))
        if self.actions is not None:
            object.__setattr__(self, "actions", tuple(int(a) for a in self.actions))
        if self.poses is not None:
            object.__setattr__(self, "poses", tuple(self.poses))
        check_actions(self.actions, self.tilt_step_deg)
        check_locations(self)
        check_poses(self)

    def __repr__(self):
        actions = "no" if self.actions is None else len(self.actions)
        return (f"Episode(episode_id={self.episode_id!r}, scene={self.scan!r}, split={self.split!r}, "
                f"{actions} actions, source={self.source!r})")

    @property
    def scan(self) -> str:
        """The scene's name: ``"mp3d/17DRP5sb8fy/17DRP5sb8fy.glb"`` -> ``"17DRP5sb8fy"``."""
        return PurePosixPath(self.scene_id).stem

    @property
    def goal(self) -> np.ndarray | None:
        """(3,) the first goal, else the end of the reference path, else None."""
        if len(self.goals):
            return self.goals[0]
        return self.reference_path[-1] if len(self.reference_path) else None


def read_only_points(points) -> np.ndarray:
    """(N, 3) float64 read-only copy of ``points`` (None gives N = 0)."""
    array = np.array(no_points() if points is None else points, dtype=np.float64).reshape(-1, 3)
    array.flags.writeable = False
    return array


def check_actions(actions, tilt_step_deg: float | None = None) -> None:
    """FieldError unless ``actions`` (or None) are known ids ending with their only STOP, with looks only in
    an action space that has a ``tilt_step_deg``."""
    if actions is None:
        return
    if not actions:
        raise FieldError("actions", "empty; a trajectory ends with STOP (0)")
    for i, action in enumerate(actions):
        if action not in PRIMITIVES:
            raise FieldError(f"actions[{i}]", f"unknown action id {action} (expected one of {PRIMITIVES})")
        if action in LOOKS and tilt_step_deg is None:
            raise FieldError(f"actions[{i}]", f"{KINDS[action]} ({action}) in an action space without looks "
                                              "(R2R-CE has none; give a tilt step: actions.tilt_step_deg)")
    if actions[-1] != STOP:
        raise FieldError(f"actions[{len(actions) - 1}]", f"the last action is {actions[-1]}; expected STOP (0)")
    if STOP in actions[:-1]:
        raise FieldError(f"actions[{actions.index(STOP)}]", "STOP before the last action")


def check_locations(episode: Episode) -> None:
    """FieldError unless the logged locations fit the actions: one at the start, one after each forward,
    no forward step longer than twice the forward step."""
    locations = episode.locations
    if locations is None:
        return
    if episode.actions is None:
        raise FieldError("locations", "given without actions")
    if episode.poses is not None:
        raise FieldError("locations", "given together with poses; give one of them")
    forwards = episode.actions.count(FORWARD)
    if len(locations) != forwards + 1:
        raise FieldError("locations", f"{len(locations)} locations for {forwards} forward actions; expected "
                                      f"{forwards + 1} (one at the start and one after each forward)")
    offset = float(np.linalg.norm(locations[0] - episode.start.position))
    if offset > POSITION_TOL_M:
        raise FieldError("locations[0]", f"is {offset:.3f} m from the start position; expected the same point")
    steps = np.linalg.norm(np.diff(locations, axis=0), axis=1)
    too_long = np.flatnonzero(steps > 2.0 * episode.forward_step_m)
    if too_long.size:
        i = int(too_long[0])
        raise FieldError(f"locations[{i + 1}]", f"is {steps[i]:.3f} m from the previous location, more than "
                                               f"twice the {episode.forward_step_m:g} m forward step")


def check_poses(episode: Episode) -> None:
    """FieldError unless the explicit poses start at the start pose and each follows from the previous one
    by the action taken there."""
    poses = episode.poses
    if poses is None:
        return
    if episode.actions is None:
        raise FieldError("poses", "given without actions (infer them with infer_actions)")
    if len(poses) != len(episode.actions):
        raise FieldError("poses", f"{len(poses)} poses for {len(episode.actions)} actions; expected the pose "
                                  "before each action")
    moved = float(np.linalg.norm(poses[0].position - episode.start.position))
    turned = math.degrees(abs(wrap_angle(poses[0].yaw - episode.start.yaw)))
    if moved > POSITION_TOL_M or turned > YAW_TOL_DEG:
        raise FieldError("poses[0]", f"is {moved:.3f} m and {turned:.1f} degrees from the start pose; expected "
                                     "the start pose")
    tilted = next((i for i, pose in enumerate(poses) if pose.pitch != 0.0), None)
    if tilted is not None:
        raise FieldError(f"poses[{tilted}]", "is pitched; explicit poses are the level body, the sensors' pitch "
                                             "comes from the LOOK_UP / LOOK_DOWN actions")
    positions, yaws = pose_arrays(poses)
    kinds = transition_actions(positions, yaws, episode.forward_step_m, episode.turn_step_deg)
    expected = np.asarray(episode.actions[:-1], dtype=np.int64)
    # a look leaves the body where it was, which transition_actions reads as a blocked forward
    stayed = np.linalg.norm(np.diff(positions, axis=0), axis=1) <= POSITION_TOL_M
    kinds = np.where(np.isin(expected, LOOKS) & (kinds == FORWARD) & stayed, expected, kinds)
    wrong = np.flatnonzero(kinds != expected)
    if wrong.size:
        i = int(wrong[0])
        action = episode.actions[i]
        raise FieldError(f"poses[{i + 1}]", f"does not follow from the previous pose by action {action} "
                                            f"({KINDS[action]}): " + transition_message(
                                                positions[i:i + 2], yaws[i:i + 2], episode.forward_step_m,
                                                episode.turn_step_deg))
