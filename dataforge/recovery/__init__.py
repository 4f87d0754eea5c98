"""Recovery data: DAgger-style rollouts that leave the expert's path, every pose labelled by the expert.

    rollouts, stats = recovery_rollouts(episode, scene, RecoveryConfig(beta=0.2, rollouts=2, seed=0))
    for rollout in rollouts:
        samples = recovery_step_samples(rollout, action_space, future_actions=3, history_frames=8)

motion: the agent as a cylinder moving through the scene mesh (collision, sliding, floor following);
oracle: the expert's next primitive action from any pose; rollouts: the perturbed rollouts and their samples.
"""
from dataforge.recovery.motion import R2R_CE_AGENT, RXR_CE_AGENT, AgentBody, Collider
from dataforge.recovery.oracle import Oracle
from dataforge.recovery.rollouts import (DEVIATIONS, OraclePlans, RecoveryConfig, RecoveryStats, Rollout,
                                         recovery_rollouts, recovery_step_samples, rollout_rng)

__all__ = ["DEVIATIONS", "R2R_CE_AGENT", "RXR_CE_AGENT", "AgentBody", "Collider", "Oracle", "OraclePlans",
           "RecoveryConfig", "RecoveryStats", "Rollout", "recovery_rollouts", "recovery_step_samples", "rollout_rng"]
