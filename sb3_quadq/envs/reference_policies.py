"""Reference controllers that show whether a task separates good control from bad (``python -m sb3_quadq.task_validity``).

Each has SB3's ``predict`` on a batch of the env's Dict observations and returns physical actions, so it runs
wherever a model does (``sb3_quadq.evaluation.run_test_episodes``):

- ``zero``: the zero action (do nothing: no yaw acceleration / no acceleration);
- ``full_positive`` / ``full_negative``: the box's upper / lower bound at every step (lane change: full yaw
  acceleration one way; ramp merge: full acceleration / full braking);
- ``random``: uniform on the symmetric box [-m, m], m = min(|low|, high) (the asymmetric merge box's midpoint is
  -1 m/s², which stops the ego on the ramp: every untrained actor starts there, but it says nothing of the task);
- ``pd``: a PD controller on ``control_error`` / ``control_error_rate`` with hand-tuned gains per task;
- ``pd_noise``: the PD plus Gaussian noise of ``noise_std`` in the action's units (default 1), clipped to the box.

The PD is computed element by element (no matrix products), so its actions do not depend on the batch size.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces

from sb3_quadq.envs.lane_change import LaneChangeEnv
from sb3_quadq.envs.ramp_merge import RampMergeEnv

#: (k_p, k_d) for each control-error channel, (channel 0, channel 1). Lane change: from a pole placement on the
#: linearised lateral dynamics; its second channel is the lateral speed error v·sin(heading error) [m/s], so 0.128 and
#: 0.24 are the heading gains 3.2 and 6.0 of a controller on the raw heading error [rad] divided by 25 m/s. Ramp
#: merge: a = 0.1 m⁻¹s⁻²·(position error) + 0.6 s⁻¹·(speed error) in m/s².
PD_GAINS = {LaneChangeEnv: ((0.36, 0.4), (0.128, 0.24)), RampMergeEnv: ((1.0, 3.0), (0.3, 0.0))}

REFERENCE_POLICIES = ("zero", "full_positive", "full_negative", "random", "pd", "pd_noise")


def pd_gains(env: Any) -> tuple[tuple[float, float], tuple[float, float]]:
    """The scripted PD's gains for ``env`` (a gymnasium env or its unwrapped task env)."""
    for env_class, gains in PD_GAINS.items():
        if isinstance(getattr(env, "unwrapped", env), env_class):
            return gains
    raise ValueError(f"No scripted PD gains for {type(getattr(env, 'unwrapped', env)).__name__}; known: "
                     f"{[c.__name__ for c in PD_GAINS]}")  # fmt: skip


def pd_action(obs: dict[str, np.ndarray], gains: tuple[tuple[float, float], tuple[float, float]]) -> np.ndarray:
    """Σ_i k_p,i Δs_i + k_d,i Δs'_i for one observation (shape (1,)) or a batch (shape (n, 1))."""
    error, rate = np.asarray(obs["control_error"]), np.asarray(obs["control_error_rate"])
    action = sum(kp * error[..., i] + kd * rate[..., i] for i, (kp, kd) in enumerate(gains))
    return np.asarray(action, dtype=np.float32)[..., None]


class ReferencePolicy:
    """One of :data:`REFERENCE_POLICIES` for an env, with SB3's ``predict`` interface (physical actions).

    :param name: which controller
    :param env: the env it drives (for the action box and the PD gains)
    :param noise_std: standard deviation of ``pd_noise``'s Gaussian noise, in the action's units
    :param seed: seed of ``random`` and ``pd_noise``
    """

    def __init__(self, name: str, env: Any, noise_std: float = 1.0, seed: int = 0) -> None:
        if name not in REFERENCE_POLICIES:
            raise ValueError(f"Unknown reference policy {name!r}; allowed: {list(REFERENCE_POLICIES)}")
        if not isinstance(env.action_space, spaces.Box) or env.action_space.shape != (1,):
            raise ValueError(f"Reference policies need a Box action space of shape (1,), got {env.action_space}")
        self.name = name
        self.low, self.high = float(env.action_space.low[0]), float(env.action_space.high[0])
        self.gains = pd_gains(env) if name.startswith("pd") else None
        self.noise_std = noise_std
        self.rng = np.random.default_rng(seed)

    def predict(self, observation: dict[str, np.ndarray], state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, None]:  # fmt: skip
        """Actions for a batch of observations (``deterministic`` is ignored: ``random`` and ``pd_noise`` are random).

        :return: actions of shape (n, 1) and ``None`` (no recurrent state)
        """
        n = len(observation["control_error"])
        if self.name == "zero":
            action = np.zeros((n, 1), dtype=np.float32)
        elif self.name == "full_positive":
            action = np.full((n, 1), self.high, dtype=np.float32)
        elif self.name == "full_negative":
            action = np.full((n, 1), self.low, dtype=np.float32)
        elif self.name == "random":
            bound = min(-self.low, self.high)
            action = self.rng.uniform(-bound, bound, size=(n, 1)).astype(np.float32)
        else:
            action = pd_action(observation, self.gains)
            if self.name == "pd_noise":
                action = action + self.rng.normal(0.0, self.noise_std, size=(n, 1)).astype(np.float32)
        return np.clip(action, self.low, self.high), None

    def get_vec_normalize_env(self) -> None:
        """No observation normalisation (the interface ``run_test_episodes`` reads)."""
        return None
