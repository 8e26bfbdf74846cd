"""highway-env's per-vehicle controllers (lane-centre steering, IDM, IDM + MOBIL), with scalar clips.

``np.clip`` of a Python float costs 3.5 µs where ``min(max())`` costs 0.2 µs, and highway-env 1.12.1's traffic calls
it about 45 times per env step on our roads: with these overrides an env step is about a fifth shorter. Each method
is highway-env's own, line for line, with ``np.clip`` of a scalar replaced by :func:`clip`, which gives the same
value (NaN included); ``tests/test_envs.py`` checks that episodes are bit for bit those of highway-env's methods.
"""

from __future__ import annotations

import numpy as np
from highway_env import utils
from highway_env.road.road import LaneIndex
from highway_env.vehicle.controller import ControlledVehicle
from highway_env.vehicle.kinematics import Vehicle


def clip(value: float, low: float, high: float) -> float:
    """``np.clip`` of one number (NaN stays NaN)."""
    return min(max(value, low), high)


class ScalarSteeringMixin:
    """``ControlledVehicle.steering_control`` with scalar clips."""

    def steering_control(self, target_lane_index: LaneIndex) -> float:
        target_lane = self.road.network.get_lane(target_lane_index)
        lane_coords = target_lane.local_coordinates(self.position)
        lane_next_coords = lane_coords[0] + self.speed * self.TAU_PURSUIT
        lane_future_heading = target_lane.heading_at(lane_next_coords)
        # Lateral position control, lateral speed to heading
        lateral_speed_command = -self.KP_LATERAL * lane_coords[1]
        heading_command = np.arcsin(clip(lateral_speed_command / utils.not_zero(self.speed), -1, 1))
        heading_ref = lane_future_heading + clip(heading_command, -np.pi / 4, np.pi / 4)
        # Heading control, heading rate to steering angle
        heading_rate_command = self.KP_HEADING * utils.wrap_to_pi(heading_ref - self.heading)
        slip_angle = np.arcsin(clip(self.LENGTH / 2 / utils.not_zero(self.speed) * heading_rate_command, -1, 1))
        steering_angle = np.arctan(2 * np.tan(slip_angle))
        steering_angle = clip(steering_angle, -self.MAX_STEERING_ANGLE, self.MAX_STEERING_ANGLE)
        return float(steering_angle)


class ScalarIDMMixin(ScalarSteeringMixin):
    """``IDMVehicle.act`` (as :meth:`idm_mobil_act`) and ``IDMVehicle.acceleration`` with scalar clips."""

    def idm_mobil_act(self) -> None:
        """IDM longitudinally, MOBIL lane changes and lane-centre steering laterally (``IDMVehicle.act``)."""
        if self.crashed:
            return
        action = {}
        self.follow_road()
        if self.enable_lane_change:
            self.change_lane_policy()
        action["steering"] = self.steering_control(self.target_lane_index)
        action["steering"] = clip(action["steering"], -self.MAX_STEERING_ANGLE, self.MAX_STEERING_ANGLE)
        front_vehicle, rear_vehicle = self.road.neighbour_vehicles(self, self.lane_index)
        action["acceleration"] = self.acceleration(ego_vehicle=self, front_vehicle=front_vehicle, rear_vehicle=rear_vehicle)
        # When changing lane, check both current and target lanes
        if self.lane_index != self.target_lane_index:
            front_vehicle, rear_vehicle = self.road.neighbour_vehicles(self, self.target_lane_index)
            target_idm_acceleration = self.acceleration(
                ego_vehicle=self, front_vehicle=front_vehicle, rear_vehicle=rear_vehicle
            )
            action["acceleration"] = min(action["acceleration"], target_idm_acceleration)
        action["acceleration"] = clip(action["acceleration"], -self.ACC_MAX, self.ACC_MAX)
        # Skip ControlledVehicle.act(), or the command will be overridden.
        Vehicle.act(self, action)

    def acceleration(
        self, ego_vehicle: ControlledVehicle, front_vehicle: Vehicle = None, rear_vehicle: Vehicle = None
    ) -> float:
        """The IDM acceleration of ``ego_vehicle`` behind ``front_vehicle`` with this vehicle's parameters."""
        if not ego_vehicle or not isinstance(ego_vehicle, Vehicle):
            return 0
        ego_target_speed = getattr(ego_vehicle, "target_speed", 0)
        if ego_vehicle.lane and ego_vehicle.lane.speed_limit is not None:
            ego_target_speed = clip(ego_target_speed, 0, ego_vehicle.lane.speed_limit)
        acceleration = self.COMFORT_ACC_MAX * (
            1 - np.power(max(ego_vehicle.speed, 0) / abs(utils.not_zero(ego_target_speed)), self.DELTA)
        )
        if front_vehicle:
            d = ego_vehicle.lane_distance_to(front_vehicle)
            gap_ratio = self.desired_gap(ego_vehicle, front_vehicle) / utils.not_zero(d)
            acceleration -= self.COMFORT_ACC_MAX * np.power(gap_ratio, 2)
        return acceleration
