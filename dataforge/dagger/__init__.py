"""Closed-loop rollouts (DAgger, as StreamVLN runs it) with a policy of the user's in the loop, and VLN-CE's
closed-loop metrics. ``loop``: the batched loop; ``metrics``: the metrics and table rollouts' columns.

    policy = worker_policy(recipe.dagger)
    results = run_rollouts(episodes, scene, eyes, recipe.dagger, policy, distances)
"""
from .loop import (SOURCE, Eyes, PolicyCall, RolloutResult, beta, reference_locations, rollout_row,
                   run_rollouts, set_worker_index, worker_policy)
from .metrics import (METRIC_COLUMNS, SUCCESS_DISTANCE_M, closed_loop_metrics, dtw_m, ndtw, path_length_m,
                      rollout_features, summary, summary_line)

__all__ = ["SOURCE", "Eyes", "PolicyCall", "RolloutResult", "beta", "reference_locations", "rollout_row",
           "run_rollouts", "set_worker_index", "worker_policy", "METRIC_COLUMNS", "SUCCESS_DISTANCE_M", "closed_loop_metrics",
           "dtw_m", "ndtw", "path_length_m", "rollout_features", "summary", "summary_line"]
