"""Ego vehicles and their action types, in physical units.

- Lane change (paper §4.1): the action is the yaw acceleration a_lt [rad/s²]. It is integrated to a yaw
  rate ω (bounded), which the kinematic bicycle of highway-env realises exactly through the steering angle
  δ = atan(2 tan(asin(ω L / (2 v)))). Longitudinal control is the paper's adapted IDM (eq. 13).
- Ramp merge (paper §4.2): the action is the longitudinal acceleration a_lg [m/s²] in [-4.5, 2.5]; lateral
  control follows the centre of the target lane (highway-env's ``steering_control``), which the env switches
  to the main lane when the gap-selection module allows the merge.
- Joint tasks (the paper's §6 future work): the action is ``[a_lt, a_lg]``, the yaw acceleration of the lane change
  and the longitudinal acceleration of the merge, each with its single-direction bounds; both are the agent's.

Actions outside the bounds are clipped; an action containing NaN raises ``ValueError``. ``road.act()`` calls
``act()`` without argument every frame, so both egos store the RL command and recompute only what is theirs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from gymnasium import spaces
from highway_env.envs.common.action import ActionType
from highway_env.road.road import LaneIndex
from highway_env.vehicle.controller import ControlledVehicle
from highway_env.vehicle.kinematics import Vehicle

from sb3_quadq.envs.controllers import ScalarSteeringMixin, clip
from sb3_quadq.envs.road import FastLaneMixin, FastRoad


@dataclass(frozen=True)
class AdaptedIDM:
    """The paper's adapted IDM (eq. 13): a = a_m (1 - max((v/v0)^δ, (s*/s)²)), s* = s0 + vT + vΔv / (2√(a_m b)).

    The max (instead of IDM's sum) is the paper's adaptation against overly conservative driving.

    :param s0: minimum bumper gap [m]
    :param time_headway: T [s]
    :param a_max: a_m [m/s²]
    :param comfort_decel: b [m/s²]
    :param delta: δ
    :param max_decel: hard braking limit of the vehicle [m/s²]
    """

    s0: float = 1.0
    time_headway: float = 1.0
    a_max: float = 2.0
    comfort_decel: float = 1.5
    delta: float = 4.0
    max_decel: float = 9.0

    def acceleration(self, speed: float, desired_speed: float, gap: float | None = None, lead_speed: float = 0.0) -> float:
        """IDM acceleration [m/s²] for a bumper ``gap`` [m] to a leader at ``lead_speed`` (``None``: free road)."""
        free = (max(speed, 0.0) / max(desired_speed, 1e-3)) ** self.delta
        interaction = 0.0
        if gap is not None:
            s_star = self.s0 + max(
                0.0, speed * self.time_headway + speed * (speed - lead_speed) / (2 * np.sqrt(self.a_max * self.comfort_decel))
            )
            interaction = (s_star / max(gap, 0.1)) ** 2
        return float(np.clip(self.a_max * (1.0 - max(free, interaction)), -self.max_decel, self.a_max))


def steering_for_yaw_rate(yaw_rate: float, speed: float, length: float) -> float:
    """Steering angle [rad] that makes highway-env's kinematic bicycle turn at ``yaw_rate`` [rad/s].

    The bicycle has heading rate v sin β / (L/2) with β = atan(½ tan δ), so δ = atan(2 tan(asin(ω L / (2 v)))).
    """
    ratio = float(np.clip(yaw_rate * length / (2.0 * max(speed, 1e-3)), -0.99, 0.99))
    return float(np.arctan(2.0 * np.tan(np.arcsin(ratio))))


class YawControlledVehicle(FastLaneMixin, Vehicle):
    """Lane-change ego: yaw acceleration from the agent, adapted IDM longitudinally.

    :param road: the road
    :param position: initial position [m]
    :param heading: initial heading [rad]
    :param speed: initial speed [m/s]
    :param target_speed: desired speed v0 of the IDM [m/s]
    :param max_yaw_rate: bound on the integrated yaw rate [rad/s]
    :param idm: longitudinal model
    """

    MIN_SPEED = 0.0

    def __init__(
        self,
        road: FastRoad,
        position: np.ndarray,
        heading: float = 0.0,
        speed: float = 0.0,
        target_speed: float = 25.0,
        max_yaw_rate: float = 0.5,
        idm: AdaptedIDM | None = None,
    ) -> None:
        super().__init__(road, position, heading, speed)
        self.target_speed = target_speed
        self.max_yaw_rate = max_yaw_rate
        self.idm = idm or AdaptedIDM()
        self.yaw_rate = 0.0
        self.yaw_acceleration = 0.0
        # Lanes whose leader the IDM respects: the current lane, plus the target lane once commanded.
        self.target_lane_index: LaneIndex | None = None

    def _leader_acceleration(self, lane_index: LaneIndex) -> float:
        front, _ = self.road.neighbour_vehicles(self, lane_index)
        desired = self.target_speed
        if front is None:
            return self.idm.acceleration(self.speed, desired)
        gap = self.lane_distance_to(front, self.road.network.get_lane(lane_index)) - (self.LENGTH + front.LENGTH) / 2
        return self.idm.acceleration(self.speed, desired, gap, getattr(front, "speed", 0.0))

    def idm_acceleration_behind(self, front, distance: float | None = None) -> float:
        """Adapted-IDM acceleration the ego would have behind ``front`` (``None``: free road) [m/s²].

        :param front: the vehicle ahead, or ``None``
        :param distance: centre-to-centre distance to it along the road [m] (default: the difference in world x)
        """
        if front is None:
            return self.idm.acceleration(self.speed, self.target_speed)
        distance = front.position[0] - self.position[0] if distance is None else distance
        gap = distance - (self.LENGTH + front.LENGTH) / 2
        return self.idm.acceleration(self.speed, self.target_speed, gap, getattr(front, "speed", 0.0))

    def act(self, action: dict | None = None) -> None:
        """Recompute the IDM acceleration; the yaw acceleration is the stored agent command."""
        if self.crashed:
            return
        acceleration = self._leader_acceleration(self.lane_index)
        if self.target_lane_index is not None and self.target_lane_index != self.lane_index:
            acceleration = min(acceleration, self._leader_acceleration(self.target_lane_index))
        self.action["acceleration"] = acceleration

    def step(self, dt: float) -> None:
        if self.crashed:
            self.yaw_rate = 0.0
        else:
            self.yaw_rate = float(np.clip(self.yaw_rate + self.yaw_acceleration * dt, -self.max_yaw_rate, self.max_yaw_rate))
        self.action["steering"] = steering_for_yaw_rate(self.yaw_rate, self.speed, self.LENGTH)
        self.action["acceleration"] = max(self.action["acceleration"], -self.speed / dt)  # no reversing
        super().step(dt)


class JointControlledVehicle(YawControlledVehicle):
    """Ego of the joint tasks: yaw acceleration and longitudinal acceleration both from the agent.

    It keeps the adapted IDM of :class:`YawControlledVehicle` only for the decision module's question "what would
    the ego have to brake behind that vehicle" (``idm_acceleration_behind``); it does not drive with it.
    """

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.commanded_acceleration = 0.0

    def act(self, action: dict | None = None) -> None:
        """Both commands are the agent's, stored by :class:`JointAccelerationAction`."""
        if not self.crashed:
            self.action["acceleration"] = self.commanded_acceleration


class MergingVehicle(FastLaneMixin, ScalarSteeringMixin, ControlledVehicle):
    """Ramp-merge ego: longitudinal acceleration from the agent, lane-centre following laterally.

    :param road: the road
    :param position: initial position [m]
    :param heading: initial heading [rad]
    :param speed: initial speed [m/s]
    """

    MIN_SPEED = 0.0

    def __init__(self, road: FastRoad, position: np.ndarray, heading: float = 0.0, speed: float = 0.0) -> None:
        super().__init__(road, position, heading, speed)
        self.commanded_acceleration = 0.0

    def act(self, action: dict | None = None) -> None:
        """Follow the target lane's centre; the acceleration is the stored agent command."""
        if self.crashed:
            return
        self.follow_road()
        steering = clip(self.steering_control(self.target_lane_index), -self.MAX_STEERING_ANGLE, self.MAX_STEERING_ANGLE)
        steering = float(steering)
        Vehicle.act(self, {"steering": steering, "acceleration": self.commanded_acceleration})

    def step(self, dt: float) -> None:
        self.action["acceleration"] = max(self.action["acceleration"], -self.speed / dt)  # the ego cannot reverse
        super().step(dt)


def validate_action(action: np.ndarray | float, low: float | np.ndarray, high: float | np.ndarray) -> float | np.ndarray:
    """Physical action from ``action``: NaN raises, out-of-range values are clipped.

    :param action: a scalar or a one-element array (scalar bounds), or an array of the bounds' size
    :param low: lower bound (a number, or one per action entry)
    :param high: upper bound
    :return: the clipped action: a float for scalar bounds, else a float64 array of the bounds' shape
    """
    raw = np.asarray(action)
    if raw.dtype.kind not in "iuf":  # a string, None or an object would be converted, or read as NaN
        raise ValueError(f"Action must be a number or a numeric array, got {action!r}")
    value = raw.astype(np.float64).reshape(-1)
    size = np.size(low)
    if value.size != size:
        raise ValueError(f"Expected {'one action value' if size == 1 else f'{size} action values'}, "
                         f"got shape {np.shape(action)}")  # fmt: skip
    if not np.isfinite(value).all():
        raise ValueError(f"Action must be finite, got {value.tolist() if size > 1 else value[0]}")
    if np.ndim(low) == 0:
        return float(np.clip(value[0], low, high))
    return np.clip(value, low, high)


class YawAccelerationAction(ActionType):
    """Yaw acceleration a_lt in [-max_yaw_acceleration, max_yaw_acceleration] rad/s² (``Box`` of shape (1,)).

    :param env: the env
    :param max_yaw_acceleration: symmetric bound [rad/s²]
    :param max_yaw_rate: bound of the integrated yaw rate [rad/s]
    """

    def __init__(self, env, max_yaw_acceleration: float = 1.0, max_yaw_rate: float = 0.5, **kwargs) -> None:
        super().__init__(env)
        self.low, self.high = -max_yaw_acceleration, max_yaw_acceleration
        self.max_yaw_rate = max_yaw_rate
        self.last_action = 0.0

    def space(self) -> spaces.Box:
        return spaces.Box(self.low, self.high, shape=(1,), dtype=np.float32)

    @property
    def vehicle_class(self) -> type:
        return YawControlledVehicle

    @property
    def last_yaw_acceleration(self) -> float:
        """a_lt of the last step, clipped [rad/s²]."""
        return self.last_action

    def act(self, action: np.ndarray | float) -> None:
        self.last_action = validate_action(action, self.low, self.high)
        self.controlled_vehicle.yaw_acceleration = self.last_action


class LongitudinalAccelerationAction(ActionType):
    """Longitudinal acceleration a_lg in [low, high] m/s² (paper: [-4.5, 2.5]), ``Box`` of shape (1,).

    :param env: the env
    :param low: lower bound [m/s²]
    :param high: upper bound [m/s²]
    """

    def __init__(self, env, low: float = -4.5, high: float = 2.5, **kwargs) -> None:
        super().__init__(env)
        self.low, self.high = low, high
        self.last_action = 0.0

    def space(self) -> spaces.Box:
        return spaces.Box(self.low, self.high, shape=(1,), dtype=np.float32)

    @property
    def vehicle_class(self) -> type:
        return MergingVehicle

    @property
    def last_acceleration(self) -> float:
        """a_lg of the last step, clipped [m/s²]."""
        return self.last_action

    def act(self, action: np.ndarray | float) -> None:
        self.last_action = validate_action(action, self.low, self.high)
        self.controlled_vehicle.commanded_acceleration = self.last_action


class JointAccelerationAction(ActionType):
    """``[a_lt, a_lg]``: yaw acceleration in [-max_yaw_acceleration, max_yaw_acceleration] rad/s² and longitudinal
    acceleration in [low, high] m/s² (``Box`` of shape (2,)); the yaw rate it integrates to is bounded.

    :param env: the env
    :param max_yaw_acceleration: symmetric bound of a_lt [rad/s²]
    :param max_yaw_rate: bound of the integrated yaw rate [rad/s]
    :param acceleration_range: [low, high] of a_lg [m/s²]
    """

    def __init__(self, env, max_yaw_acceleration: float = 1.0, max_yaw_rate: float = 0.5,
                 acceleration_range: tuple[float, float] = (-4.5, 2.5), **kwargs) -> None:  # fmt: skip
        super().__init__(env)
        self.low = np.array([-max_yaw_acceleration, acceleration_range[0]])
        self.high = np.array([max_yaw_acceleration, acceleration_range[1]])
        self.max_yaw_rate = max_yaw_rate
        self.last_action = np.zeros(2)

    @classmethod
    def from_config(cls, env) -> JointAccelerationAction:
        """The action of a joint task, its bounds from the env's ``max_yaw_acceleration``, ``max_yaw_rate`` and
        ``acceleration_range``."""
        config = env.config
        return cls(env, config["max_yaw_acceleration"], config["max_yaw_rate"], config["acceleration_range"])

    def space(self) -> spaces.Box:
        return spaces.Box(self.low.astype(np.float32), self.high.astype(np.float32), dtype=np.float32)

    @property
    def vehicle_class(self) -> type:
        return JointControlledVehicle

    @property
    def last_yaw_acceleration(self) -> float:
        """a_lt of the last step, clipped [rad/s²]."""
        return float(self.last_action[0])

    @property
    def last_acceleration(self) -> float:
        """a_lg of the last step, clipped [m/s²]."""
        return float(self.last_action[1])

    def act(self, action: np.ndarray) -> None:
        self.last_action = validate_action(action, self.low, self.high)
        self.controlled_vehicle.yaw_acceleration = float(self.last_action[0])
        self.controlled_vehicle.commanded_acceleration = float(self.last_action[1])
