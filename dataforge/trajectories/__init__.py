"""Trajectories: the Episode type, readers for R2R-CE, RxR-CE and JSON Lines, pose replay and a follower."""
from dataforge.trajectories.episode import Episode
from dataforge.trajectories.fields import FieldError
from dataforge.trajectories.follower import follow_reference_path
from dataforge.trajectories.jsonl import read_jsonl
from dataforge.trajectories.r2r_ce import read_r2r_ce
from dataforge.trajectories.readers import READERS, read_episodes
from dataforge.trajectories.replay import dead_reckon, infer_actions, pose_arrays, replay
from dataforge.trajectories.rxr_ce import read_rxr_ce

__all__ = ["Episode", "FieldError", "READERS", "dead_reckon", "follow_reference_path", "infer_actions",
           "pose_arrays", "read_episodes", "read_jsonl", "read_r2r_ce", "read_rxr_ce", "replay"]
