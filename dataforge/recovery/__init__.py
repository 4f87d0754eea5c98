"""Recovery data: DAgger-style rollouts that leave the expert's path, every pose labelled by the expert.

    rollouts, stats = recovery_rollouts(episode, scene, recipe.recovery)   # a recipe.RecoveryConfig
    for rollout in rollouts:
        samples = recovery_step_samples(rollout, recipe.actions, future_actions=3, history_frames=8)

motion: the agent as a cylinder moving through the scene mesh (collision, sliding, floor following);
oracle: the expert's next primitive action from any pose; rollouts: the perturbed rollouts and their samples.
Their settings are the recipe's sections ``recipe.RecoveryConfig`` and ``recipe.AgentConfig``.
"""
from dataforge.recovery.motion import Collider
from dataforge.recovery.oracle import Oracle
from dataforge.recovery.rollouts import (OraclePlans, RecoveryStats, Rollout, recovery_rollouts,
                                         recovery_step_samples, rollout_rng)

__all__ = ["Collider", "Oracle", "OraclePlans", "RecoveryStats", "Rollout", "recovery_rollouts",
           "recovery_step_samples", "rollout_rng"]
