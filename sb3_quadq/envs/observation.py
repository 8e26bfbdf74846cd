"""A numpy observation (highway-env's ``KinematicObservation`` builds a pandas DataFrame every step).

Every env returns a ``spaces.Dict``:

- ``"observation"``: the state features, each divided by a scale so it is roughly in [-1, 1] (clipped to
  [-5, 5]); the envs list their entries in ``FEATURES`` as ``(name, scale, meaning)``.
- ``"control_error"``: Δs of the paper's eq. 6, one entry per channel, each signed so that a positive value
  calls for a positive action (what makes a_max·tanh(β Σ(Δs/T² + Δs'/T)) a PD controller).
- ``"control_error_rate"``: its time derivative (computed from the state, not by finite differences).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol

import numpy as np
from gymnasium import spaces
from highway_env.envs.common.observation import ObservationType


class ObservedTask(Protocol):
    """What the observation reads from a task env (``sb3_quadq.envs.base.DrivingTaskEnv``, which imports this module)."""

    FEATURES: tuple
    CONTROL_ERROR_CHANNELS: tuple

    def observation_vector(self) -> np.ndarray: ...

    def control_error(self) -> tuple[np.ndarray, np.ndarray]: ...


OBSERVATION_BOUND = 5.0
CONTROL_ERROR_BOUND = 100.0

#: Features of one surrounding vehicle slot, relative to the ego: (name, scale [unit], meaning).
VEHICLE_FEATURES = (
    ("presence", 1.0, "1 if a vehicle fills the slot, else 0 (then the other entries are the 'far, same speed' defaults)"),
    ("dx", 50.0, "longitudinal distance, other minus ego, centre to centre [m]"),
    ("dv", 10.0, "speed difference, other minus ego [m/s]"),
    ("dy", 4.0, "lateral offset, other minus ego, positive = to the ego's left [m]"),
)


#: Vehicle -> its (distance along the road, lateral position, right positive) [m].
RoadFrame = Callable[[object], tuple[float, float]]


def vehicle_slot(ego, other, absent_dx: float, frame: RoadFrame | None = None) -> list[float]:
    """Scaled :data:`VEHICLE_FEATURES` of ``other`` seen from ``ego`` (``absent_dx`` [m] if there is none).

    :param ego: the ego vehicle
    :param other: the other vehicle, or ``None``
    :param absent_dx: dx of an empty slot [m]
    :param frame: maps a vehicle to its (distance along the road, lateral position, right positive) [m] on a
        curved road (default: world x, y)
    """
    if other is None:
        return [0.0, absent_dx / VEHICLE_FEATURES[1][1], 0.0, 0.0]
    if frame is None:
        (x_other, y_other), (x_ego, y_ego) = other.position, ego.position
    else:
        (x_other, y_other), (x_ego, y_ego) = frame(other), frame(ego)
    dx = x_other - x_ego
    dv = getattr(other, "speed", 0.0) - ego.speed
    dy = -(y_other - y_ego)  # highway-env's y grows to the right
    return [1.0, dx / VEHICLE_FEATURES[1][1], dv / VEHICLE_FEATURES[2][1], dy / VEHICLE_FEATURES[3][1]]


class TaskObservation(ObservationType):
    """Dict observation read from the env's ``observation_vector`` and ``control_error`` methods.

    :param env: a :class:`sb3_quadq.envs.base.DrivingTaskEnv`
    """

    def __init__(self, env: ObservedTask, **kwargs) -> None:
        super().__init__(env)
        self.size = len(env.FEATURES)
        self.channels = len(env.CONTROL_ERROR_CHANNELS)

    def space(self) -> spaces.Dict:
        return spaces.Dict(
            {
                "observation": spaces.Box(-OBSERVATION_BOUND, OBSERVATION_BOUND, shape=(self.size,), dtype=np.float32),
                "control_error": spaces.Box(
                    -CONTROL_ERROR_BOUND, CONTROL_ERROR_BOUND, shape=(self.channels,), dtype=np.float32
                ),
                "control_error_rate": spaces.Box(
                    -CONTROL_ERROR_BOUND, CONTROL_ERROR_BOUND, shape=(self.channels,), dtype=np.float32
                ),
            }
        )

    def observe(self) -> dict[str, np.ndarray]:
        features = np.asarray(self.env.observation_vector(), dtype=np.float64)
        error, rate = self.env.control_error()
        return {
            "observation": np.clip(features, -OBSERVATION_BOUND, OBSERVATION_BOUND).astype(np.float32),
            "control_error": np.clip(error, -CONTROL_ERROR_BOUND, CONTROL_ERROR_BOUND).astype(np.float32),
            "control_error_rate": np.clip(rate, -CONTROL_ERROR_BOUND, CONTROL_ERROR_BOUND).astype(np.float32),
        }
