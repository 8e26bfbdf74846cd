import os
from typing import ClassVar

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces

from sb3_quadq.envs.mirror import Mirror

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("MPLBACKEND", "Agg")
th.set_num_threads(1)


class PointMassEnv(gym.Env):
    """
    A 1-D double integrator that must reach x = 0: the smallest task that follows the PID observation contract.

    The action is an acceleration in [-2, 1] m/s² (asymmetric, like the ramp merge); ``control_error`` is the position
    error −x and its rate −v, so a positive error calls for a positive action.
    """

    metadata: ClassVar[dict] = {"render_modes": []}

    def __init__(self, max_steps: int = 50, dt: float = 0.1):
        self.observation_space = spaces.Dict(
            {
                "observation": spaces.Box(-np.inf, np.inf, (2,), np.float32),
                "control_error": spaces.Box(-np.inf, np.inf, (1,), np.float32),
                "control_error_rate": spaces.Box(-np.inf, np.inf, (1,), np.float32),
            }
        )
        self.action_space = spaces.Box(-2.0, 1.0, (1,), np.float32)
        self.max_steps, self.dt = max_steps, dt

    def _obs(self):
        return {
            "observation": np.array([self.x / 2, self.v], dtype=np.float32),
            "control_error": np.array([-self.x], dtype=np.float32),
            "control_error_rate": np.array([-self.v], dtype=np.float32),
        }

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x, self.v, self.t = float(self.np_random.uniform(-2, 2)), 0.0, 0
        return self._obs(), {}

    def step(self, action):
        acc = float(np.clip(action[0], -2.0, 1.0))
        self.v += acc * self.dt
        self.x += self.v * self.dt
        self.t += 1
        reward = -(self.x**2) - 0.1 * self.v**2 - 0.01 * acc**2
        return self._obs(), reward, False, self.t >= self.max_steps, {}


class OneSidedPointMassEnv(PointMassEnv):
    """
    :class:`PointMassEnv` with a symmetric action box [-1, 1] and starts on one side only (``start``, default x in
    [0.5, 2]): its own mirror image about x = 0 (every entry and the action change sign), for mirror augmentation.
    """

    def __init__(self, start: tuple[float, float] = (0.5, 2.0)):
        super().__init__()
        self.action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.start = start

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x = float(self.np_random.uniform(*self.start))
        return self._obs(), {}

    def mirror_map(self) -> Mirror:
        sizes = {key: space.shape[0] for key, space in self.observation_space.spaces.items()}
        return Mirror(
            sources={key: np.arange(n) for key, n in sizes.items()},
            signs={key: -np.ones(n, np.float32) for key, n in sizes.items()},
            action_signs=-np.ones(1, np.float32),
        )


@pytest.fixture
def point_mass_env():
    return PointMassEnv()
