"""The paper's driving tasks as highway-env environments, registered with gymnasium on import.

- ``LaneChange-v0`` (:class:`~sb3_quadq.envs.lane_change.LaneChangeEnv`): learned yaw acceleration.
- ``RampMerge-v1`` (:class:`~sb3_quadq.envs.ramp_merge.RampMergeEnv`): learned longitudinal acceleration.
- ``RampMerge-v0`` (:class:`~sb3_quadq.envs.ramp_merge.RampMergeV0Env`): its first version, which a do-nothing
  policy passes; kept to reproduce the results made on it.
- ``LaneChangeJoint-v0`` (:class:`~sb3_quadq.envs.lane_change_joint.LaneChangeJointEnv`) and ``RampMergeJoint-v0``
  (:class:`~sb3_quadq.envs.ramp_merge_joint.RampMergeJointEnv`): the same tasks with both directions learned, the
  action ``[yaw acceleration, longitudinal acceleration]`` (the paper's §6 future work).

Entry points are import strings, so ``SubprocVecEnv`` workers and the RL Zoo (``--gym-packages sb3_quadq``) find them.
"""

from gymnasium.envs.registration import load_env_creator, register, registry

from sb3_quadq.envs.lane_change import LaneChangeEnv
from sb3_quadq.envs.lane_change_joint import LaneChangeJointEnv
from sb3_quadq.envs.metrics import METRIC_KEYS, TRACE_KEYS
from sb3_quadq.envs.ramp_merge import RampMergeEnv, RampMergeV0Env
from sb3_quadq.envs.ramp_merge_joint import RampMergeJointEnv

ENV_IDS = {
    "LaneChange-v0": "sb3_quadq.envs.lane_change:LaneChangeEnv",
    "RampMerge-v1": "sb3_quadq.envs.ramp_merge:RampMergeEnv",
    "RampMerge-v0": "sb3_quadq.envs.ramp_merge:RampMergeV0Env",
    "LaneChangeJoint-v0": "sb3_quadq.envs.lane_change_joint:LaneChangeJointEnv",
    "RampMergeJoint-v0": "sb3_quadq.envs.ramp_merge_joint:RampMergeJointEnv",
}

for _env_id, _entry_point in ENV_IDS.items():
    if _env_id not in registry:  # importing twice (or reloading) must not register twice
        register(id=_env_id, entry_point=_entry_point)



def default_reward_weights(env_id: str) -> dict[str, float]:
    """A task's default reward weights, the paper's Table 1 values (its env class's default config)."""
    return dict(load_env_creator(ENV_IDS[env_id]).default_config()["reward_weights"])


__all__ = [
    "ENV_IDS",
    "METRIC_KEYS",
    "TRACE_KEYS",
    "LaneChangeEnv",
    "LaneChangeJointEnv",
    "RampMergeEnv",
    "RampMergeJointEnv",
    "RampMergeV0Env",
    "default_reward_weights",
]
