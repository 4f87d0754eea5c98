"""Closed-loop metrics of one rollout, as VLN-CE defines them (habitat_extensions/measures.py and habitat-lab's
nav measures), over the positions the agent visited and their distances to the goal:

- ``distance_to_goal`` (navigation error): the geodesic distance from where the agent ended to the goal;
- ``success``: 1 when the agent called STOP less than ``success_distance_m`` (3 m) from the goal, else 0;
- ``oracle_success``: 1 when any visited position was less than ``success_distance_m`` from the goal;
- ``spl``: success * d0 / max(d0, path_length), d0 the geodesic distance from the start to the goal;
- ``ndtw``: exp(-DTW(path, reference) / (|reference| * d_th)), d_th = ``success_distance_m``, DTW with
  Euclidean point distances over the path without repeated consecutive positions (Ilharco et al. 2019);
- ``sdtw``: success * ndtw;
- ``path_length``: the sum of Euclidean distances between consecutive positions, metres;
- ``steps``: the actions taken, STOP included (VLN-CE's steps_taken).
"""
from __future__ import annotations

import math

import numpy as np

SUCCESS_DISTANCE_M = 3.0  # VLN-CE's SUCCESS_DISTANCE (and nDTW's d_th)


def path_length_m(positions) -> float:
    """Metres along the polyline ``positions`` (N, 3)."""
    points = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    return float(np.linalg.norm(np.diff(points, axis=0), axis=1).sum())


def without_repeats(positions) -> np.ndarray:
    """(M, 3) ``positions`` without a position equal to the one before it (turns in place, blocked steps)."""
    points = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    keep = np.ones(len(points), bool)
    keep[1:] = np.any(points[1:] != points[:-1], axis=1)
    return points[keep]


def dtw_m(path, reference) -> float:
    """Dynamic time warping distance (metres) between ``path`` (N, 3) and ``reference`` (M, 3): the least sum
    of Euclidean distances over a monotone alignment of both from first to last point."""
    a = np.asarray(path, dtype=np.float64).reshape(-1, 3)
    b = np.asarray(reference, dtype=np.float64).reshape(-1, 3)
    cost = np.linalg.norm(a[:, None, :] - b[None, :, :], axis=2)
    total = np.full((len(a) + 1, len(b) + 1), np.inf)
    total[0, 0] = 0.0
    for i in range(1, len(a) + 1):
        row, above = total[i], total[i - 1]
        # min(above-left, above) for every column at once; the left neighbour needs a running pass
        diagonal_or_up = np.minimum(above[:-1], above[1:]) + cost[i - 1]
        for j in range(1, len(b) + 1):
            row[j] = min(diagonal_or_up[j - 1], row[j - 1] + cost[i - 1, j - 1])
    return float(total[-1, -1])


def ndtw(path, reference, threshold_m: float = SUCCESS_DISTANCE_M) -> float:
    """Normalised DTW of ``path`` against ``reference`` (repeated consecutive path positions dropped)."""
    reference = np.asarray(reference, dtype=np.float64).reshape(-1, 3)
    return math.exp(-dtw_m(without_repeats(path), reference) / (len(reference) * threshold_m))


def closed_loop_metrics(positions, start_distance_m: float, final_distance_m: float, nearest_distance_m: float,
                        reference, stopped: bool, success_distance_m: float = SUCCESS_DISTANCE_M) -> dict:
    """The metrics of one rollout: ``positions`` (N, 3) the agent's position at the start and after each
    action (N = steps + 1); geodesic metres to the goal from the start (d0), from the last position and from
    the visited position nearest to it (oracle navigation error); ``reference`` (M, 3) the reference path's
    dense locations; ``stopped`` whether it ended by calling STOP (not by running out of steps)."""
    length = path_length_m(positions)
    success = int(bool(stopped) and final_distance_m < success_distance_m)
    normalised = ndtw(positions, reference, success_distance_m)
    return {
        "distance_to_goal": float(final_distance_m),
        "success": success,
        "oracle_success": int(nearest_distance_m < success_distance_m),
        # habitat-lab's SPL; a start at the goal (d0 = 0) that does not move is 0 / 0 there: its success here
        "spl": success * start_distance_m / max(start_distance_m, length) if max(start_distance_m, length) > 0
        else float(success),
        "ndtw": normalised,
        "sdtw": success * normalised,
        "path_length": length,
        "steps": len(np.asarray(positions).reshape(-1, 3)) - 1,
    }


# The columns of table rollouts: one row per rollout, its closed-loop metrics (VLN-CE's names).
METRIC_COLUMNS = ("distance_to_goal", "success", "oracle_success", "spl", "ndtw", "sdtw", "path_length", "steps",
                  "collisions", "interventions", "expert_steps", "policy_steps")


def rollout_features() -> list:
    """The columns of table rollouts (data/rollouts), declared once for the schema, meta/info.json and the card."""
    import pyarrow as pa

    from ..shards import value, values

    return [
        value("sample_id", pa.string(), "<split>/<rollout episode id>: the rollout's rows in the other tables "
                                        "carry this episode id (absent there when the keep filters dropped it)"),
        value("split", pa.string(), "dataset split of the episode"),
        value("scene_id", pa.string(), "scene id as written in the episode file"),
        value("episode_id", pa.string(), "the rollout's episode id: <source episode id>-d<round>"),
        value("source_episode_id", pa.string(), "the episode the rollout follows the instruction of"),
        value("round", pa.int32(), "DAgger round (dagger.round)"),
        value("policy", pa.string(), "the policy that drove it (dagger.policy)"),
        value("beta", pa.float64(), "probability that the expert acted at a decision: p^round"),
        value("kept", pa.bool_(), "whether the rollout passed the keep filters (its rows are in the dataset)"),
        value("stopped", pa.bool_(), "whether it ended by calling STOP (false: it ran out of dagger.max_steps)"),
        value("distance_to_goal", pa.float64(), "geodesic metres from where it ended to the goal (navigation error)"),
        value("success", pa.int32(), "1 when it called STOP less than dagger.success_distance_m (3 m) from the goal"),
        value("oracle_success", pa.int32(), "1 when any position it visited was less than 3 m from the goal"),
        value("spl", pa.float64(), "success * d0 / max(d0, path_length), d0 the geodesic start-goal distance"),
        value("ndtw", pa.float64(), "exp(-DTW(path, reference) / (|reference| * 3 m)) (Ilharco et al. 2019)"),
        value("sdtw", pa.float64(), "success * ndtw"),
        value("path_length", pa.float64(), "metres walked: the sum of distances between consecutive positions"),
        value("steps", pa.int32(), "actions taken, STOP included"),
        value("collisions", pa.int32(), "forward steps that geometry blocked or deflected (slid)"),
        value("interventions", pa.int32(), "times the expert took over (a run of disagreements, a STOP far from "
                                           "the goal)"),
        value("expert_steps", pa.int32(), "actions the expert took (beta draws and interventions)"),
        value("policy_steps", pa.int32(), "actions the policy took"),
        values("path", pa.float64(), "the positions visited, flattened [x0, y0, z0, x1, ...] metres (Habitat "
                                     "frame): the start, then the position after each action"),
        values("expert_acted", pa.bool_(), "per action taken, whether the expert took it (else the policy)"),
        values("intervention_steps", pa.int32(), "indices of the actions the expert took when it took over"),
        values("reference", pa.float64(), "the reference path's dense locations that nDTW compares with, "
                                          "flattened [x0, y0, z0, ...] metres"),
        values("goal", pa.float64(), "the goal [x, y, z] in metres"),
    ]


def summary(totals: dict) -> dict:
    """Means of the metrics over the rollouts from their ``totals`` (``rollouts``, ``kept`` and each metric's
    sum over the rollouts, as the shards record them)."""
    count = totals.get("rollouts", 0)
    means = {name: round(totals.get(name, 0) / count, 6) if count else None for name in METRIC_COLUMNS}
    return {"rollouts": count, "kept": totals.get("kept", 0), **means}


def summary_line(metrics: dict) -> str:
    """The summary in one line, as the run prints it and the card shows it."""
    if not metrics.get("rollouts"):
        return "no rollouts"
    return (f"{metrics['rollouts']} rollouts ({metrics['kept']} kept): success {metrics['success']:.3f}, "
            f"spl {metrics['spl']:.3f}, oracle_success {metrics['oracle_success']:.3f}, "
            f"ndtw {metrics['ndtw']:.3f}, sdtw {metrics['sdtw']:.3f}, "
            f"distance_to_goal {metrics['distance_to_goal']:.2f} m, path_length {metrics['path_length']:.2f} m, "
            f"steps {metrics['steps']:.1f}, collisions {metrics['collisions']:.2f}, "
            f"interventions {metrics['interventions']:.2f} per rollout")
