"""Reference controllers that show whether a task separates good control from bad (``python -m sb3_quadq.task_validity``).

Each has SB3's ``predict`` on a batch of the env's Dict observations and returns physical actions, so it runs
wherever a model does (``sb3_quadq.evaluation.run_test_episodes``):

- ``zero``: the zero action (do nothing: no yaw acceleration / no acceleration);
- ``full_positive`` / ``full_negative``: the box's upper / lower bound at every step (lane change: full yaw
  acceleration one way; ramp merge: full acceleration / full braking);
- ``random``: uniform on the symmetric box [-m, m], m = min(|low|, high) (the asymmetric merge box's midpoint is
  -1 m/s², which stops the ego on the ramp: every untrained actor starts there, but it says nothing of the task);
- ``pd``: a PD controller on ``control_error`` / ``control_error_rate`` with hand-tuned gains per task;
- ``pd_noise``: the PD plus Gaussian noise of ``noise_std`` in the action's units (default 1), clipped to the box;
- ``pd_yaw_only`` / ``pd_acceleration_only`` (joint tasks): the PD on one axis, zero on the other; they show that
  both directions must be controlled.

The PD is computed element by element (no matrix products), so its actions do not depend on the batch size.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from gymnasium import spaces

from sb3_quadq.envs.lane_change import LaneChangeEnv
from sb3_quadq.envs.lane_change_joint import LaneChangeJointEnv
from sb3_quadq.envs.ramp_merge import RampMergeEnv
from sb3_quadq.envs.ramp_merge_joint import RampMergeJointEnv

#: Per action dimension, (k_p, k_d) for each control-error channel. Lane change: from a pole placement on the
#: linearised lateral dynamics; its second channel is the lateral speed error v·sin(heading error) [m/s], so 0.128 and
#: 0.24 are the heading gains 3.2 and 6.0 of a controller on the raw heading error [rad] divided by 25 m/s. Ramp
#: merge: a = 0.1 m⁻¹s⁻²·(position error) + 0.6 s⁻¹·(speed error) in m/s². The joint tasks: the same lateral and
#: merge gains on their channels; the joint lane change's speed and headway channels: hand-tuned on seeds 0–19.
_LATERAL = ((0.36, 0.4), (0.128, 0.24))
_MERGE = ((1.0, 3.0), (0.3, 0.0))
_HEADWAY = ((0.5, 0.0), (3.0, 3.0))
_OFF = ((0.0, 0.0), (0.0, 0.0))
PD_GAINS = {
    LaneChangeEnv: (_LATERAL,),
    RampMergeEnv: (_MERGE,),
    LaneChangeJointEnv: (_LATERAL + _OFF, _OFF + _HEADWAY),
    RampMergeJointEnv: (_LATERAL + _OFF, _OFF + _MERGE),
}

REFERENCE_POLICIES = ("zero", "full_positive", "full_negative", "random", "pd", "pd_noise")
#: The joint tasks' extra controllers: the PD on the named axis (action 0: yaw, 1: acceleration), zero on the other.
SINGLE_AXIS_POLICIES = {"pd_yaw_only": 0, "pd_acceleration_only": 1}
JOINT_REFERENCE_POLICIES = (*REFERENCE_POLICIES, *SINGLE_AXIS_POLICIES)

Gains = tuple[tuple[tuple[float, float], ...], ...]


def pd_gains(env: Any) -> Gains:
    """The scripted PD's gains for ``env`` (a gymnasium env or its unwrapped task env): per action, (k_p, k_d) per
    channel. The env's own class first, then its bases (a joint task is a subclass of its single-direction one)."""
    task_class = type(getattr(env, "unwrapped", env))
    for env_class in task_class.__mro__:
        if env_class in PD_GAINS:
            return PD_GAINS[env_class]
    raise ValueError(f"No scripted PD gains for {task_class.__name__}; known: {[c.__name__ for c in PD_GAINS]}")


def pd_action(obs: dict[str, np.ndarray], gains: Gains) -> np.ndarray:
    """a_j = Σ_i k_p,ji Δs_i + k_d,ji Δs'_i for one observation (shape (n_actions,)) or a batch (shape (n, n_actions))."""
    error, rate = np.asarray(obs["control_error"]), np.asarray(obs["control_error_rate"])
    actions = [sum(kp * error[..., i] + kd * rate[..., i] for i, (kp, kd) in enumerate(row)) for row in gains]
    return np.stack(actions, axis=-1).astype(np.float32)


def scaled_gains(gains: Gains | None, scale: Sequence[float], name: str = "pd") -> Gains:
    """``gains`` with action j's row multiplied by ``scale[j]``."""
    if gains is None:
        raise ValueError(f"gain_scale applies to the PD controllers, not to {name!r}")
    scale = [float(factor) for factor in scale]
    if len(scale) != len(gains) or not all(np.isfinite(factor) and factor > 0 for factor in scale):
        raise ValueError(f"gain_scale must be {len(gains)} finite factor(s) > 0, one per action, got {scale}")
    return tuple(tuple((factor * kp, factor * kd) for kp, kd in row) for factor, row in zip(scale, gains, strict=True))


class ReferencePolicy:
    """One of :data:`REFERENCE_POLICIES` for an env, with SB3's ``predict`` interface (physical actions).

    :param name: which controller
    :param env: the env it drives (for the action box and the PD gains)
    :param noise_std: standard deviation of ``pd_noise``'s Gaussian noise, in the action's units
    :param seed: seed of ``random`` and ``pd_noise``
    :param gain_scale: the PD's gains multiplied per action (one factor > 0 per action; ``None``: the gains as tuned),
        to map the return and the endings around the tuned controller (docs/environments.md, the joint merge)
    """

    def __init__(self, name: str, env: Any, noise_std: float = 1.0, seed: int = 0,
                 gain_scale: Sequence[float] | None = None) -> None:  # fmt: skip
        if name not in JOINT_REFERENCE_POLICIES:
            raise ValueError(f"Unknown reference policy {name!r}; allowed: {list(JOINT_REFERENCE_POLICIES)}")
        if not isinstance(env.action_space, spaces.Box) or len(env.action_space.shape) != 1:
            raise ValueError(f"Reference policies need a one-dimensional Box action space, got {env.action_space}")
        if name in SINGLE_AXIS_POLICIES and env.action_space.shape != (2,):
            raise ValueError(f"Reference policy {name!r} is for the joint tasks (actions [yaw acceleration, "
                             f"acceleration]), got the action space {env.action_space}")  # fmt: skip
        self.name = name
        self.low, self.high = env.action_space.low.astype(np.float32), env.action_space.high.astype(np.float32)
        self.gains = pd_gains(env) if name.startswith("pd") else None
        if gain_scale is not None:
            self.gains = scaled_gains(self.gains, gain_scale, name)
        self.noise_std = noise_std
        self.rng = np.random.default_rng(seed)

    def predict(self, observation: dict[str, np.ndarray], state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, None]:  # fmt: skip
        """Actions for a batch of observations (``deterministic`` is ignored: ``random`` and ``pd_noise`` are random).

        :return: actions of shape (n, n_actions) and ``None`` (no recurrent state)
        """
        shape = (len(observation["control_error"]), len(self.low))
        if self.name == "zero":
            action = np.zeros(shape, dtype=np.float32)
        elif self.name == "full_positive":
            action = np.broadcast_to(self.high, shape).copy()
        elif self.name == "full_negative":
            action = np.broadcast_to(self.low, shape).copy()
        elif self.name == "random":
            bound = np.minimum(-self.low, self.high)
            action = self.rng.uniform(-bound, bound, size=shape).astype(np.float32)
        else:
            action = pd_action(observation, self.gains)
            if self.name in SINGLE_AXIS_POLICIES:
                action[:, 1 - SINGLE_AXIS_POLICIES[self.name]] = 0.0
            if self.name == "pd_noise":
                action = action + self.rng.normal(0.0, self.noise_std, size=shape).astype(np.float32)
        return np.clip(action, self.low, self.high), None

    def get_vec_normalize_env(self) -> None:
        """No observation normalisation (the interface ``run_test_episodes`` reads)."""
        return None
