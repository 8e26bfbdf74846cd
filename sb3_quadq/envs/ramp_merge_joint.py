"""``RampMergeJoint-v0``: the ramp merge with both directions learned, ``[yaw acceleration, acceleration]``.

The paper (§4, §6) learns one direction at a time; this is ``RampMerge-v1`` (same road, traffic, gap selection,
deadline, safe-merge window, longitudinal control error) with the lane-centre controller replaced by the agent's yaw
acceleration a_lt in [-``max_yaw_acceleration``, ``max_yaw_acceleration``] = [-1, 1] rad/s², integrated to a yaw
rate bounded by ``max_yaw_rate`` = 0.5 rad/s (the lane change's ego, :class:`~sb3_quadq.envs.vehicles.JointControlledVehicle`).

Lateral target lane: the ramp, its converging (sine) part, then the acceleration lane; from the merge command on, the
rightmost main lane. The ego has to track the ramp's curve, stay in the acceleration lane until the gap-selection
module commands the merge, and steer into the gap.

Control error (eq. 6), four channels, positive = positive action on the channel's axis; channels 0–1 feed the yaw
acceleration, 2–3 the acceleration (``pid_error_to_action`` = [[1, 1, 0, 0], [0, 0, 1, 1]], QuadQ's default):
``[lateral offset to the lateral target lane's centre, measured to the right [m], lateral speed error
v·sin(lane heading − ego heading) [m/s], position error to the target slot [10 m], speed error to it [m/s]]``.

Episode end: ``RampMerge-v1``'s, with "aligned" (which starts the settle window) also asking the heading within
``success_heading_tolerance`` = 0.05 rad of the main lane, success asking the ego still aligned at the end of the
window (else the window goes on), and a failure ``"offroad"`` (penalty -200, twice the merge's failures: it comes
early, and at -100 leaving the ramp at its curve paid better than merging): before the merge command the ego's
centre leaves its lateral target lane (the ramp's lines are solid, the main lane is not yet allowed), after it the
carriageway. Reward: :func:`sb3_quadq.envs.rewards.ramp_merge_joint_reward` (both columns of Table 1).
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from sb3_quadq.envs.config import Key, weights_key
from sb3_quadq.envs.ramp_merge import CONVERGE_LENGTH, FAILURES, LANE_WIDTH, RampMergeEnv
from sb3_quadq.envs.rewards import RAMP_MERGE_JOINT_WEIGHTS, ramp_merge_gap_features, ramp_merge_joint_reward
from sb3_quadq.envs.vehicles import JointAccelerationAction, JointControlledVehicle

CURVATURE_STEP = 0.5  # [m] half-step of the lane heading's finite difference (the sine part's curvature)


class RampMergeJointEnv(RampMergeEnv):
    """Merge from an on-ramp into a gap of the rightmost lane, the RL action being ``[yaw acceleration, acceleration]``.

    :param config: config overrides (see ``default_config`` and the module docstring)
    :param render_mode: ``None``, ``"human"`` or ``"rgb_array"``
    """

    FEATURES = (
        *RampMergeEnv.FEATURES[: RampMergeEnv.N_EGO_FEATURES],
        ("lane_heading_error", 0.2, "lateral target lane's heading minus the ego's, left positive [rad]"),
        ("lane_curvature", 0.01, "curvature of the lateral target lane at the ego, left positive [1/m]"),
        ("yaw_rate", 0.5, "ego yaw rate, left positive [rad/s]"),
        ("yaw_acceleration", 1.0, "last applied yaw acceleration, left positive [rad/s²]"),
        ("acceleration", 3.0, "last applied longitudinal acceleration [m/s²]"),
        *RampMergeEnv.FEATURES[RampMergeEnv.N_EGO_FEATURES :],
    )
    N_EGO_FEATURES = RampMergeEnv.N_EGO_FEATURES + 5
    TASK = "ramp_merge_joint"
    CONTROL_ERROR_CHANNELS = ("lateral_offset_right [m]", "lateral_speed_error [m/s]", *RampMergeEnv.CONTROL_ERROR_CHANNELS)
    TASK_SCHEMA: ClassVar[dict] = {
        **RampMergeEnv.TASK_SCHEMA,
        "max_yaw_acceleration": Key("float", 0.01, 10.0, default=1.0),  # [rad/s²] action bound (the lane change's)
        "max_yaw_rate": Key("float", 0.01, 2.0, default=0.5),  # [rad/s]
        "success_heading_tolerance": Key("float", 0.001, 0.5, default=0.05),  # [rad] to the main lane at alignment
        "reward_weights": weights_key(RAMP_MERGE_JOINT_WEIGHTS),
        **{f"{reason}_penalty": Key("float", -1e6, 0.0, default=-100.0) for reason in FAILURES},
        # An early end: at -100, leaving the ramp at its curve (the zero action) returned -171, above the PD's -183.
        "offroad_penalty": Key("float", -1e6, 0.0, default=-200.0),
    }

    _lane_frame_cache: tuple | None = None  # (the step's key, _lane_frame()): see _lane_frame

    def _make_action_type(self) -> JointAccelerationAction:
        return JointAccelerationAction.from_config(self)

    def _make_ego(self, position: np.ndarray, speed: float) -> JointControlledVehicle:
        return JointControlledVehicle(self.road, position, 0.0, speed, speed, self.config["max_yaw_rate"])

    def _reset(self) -> None:
        self._lane_frame_cache = None
        super()._reset()
        self.vehicle.target_lane_index = self.lateral_target_lane()

    # ------------------------------------------------------------------------------------------ lateral
    def lateral_target_lane(self) -> tuple:
        """The lane whose centre the ego should follow now (module docstring)."""
        x = self.vehicle.position[0]
        if self.merge_commanded:
            return self.main_lane if x < self.lane_end_x else ("c", "d", self.main_lane[2])
        if x < self.merge_x - CONVERGE_LENGTH:
            return ("j", "k", 0)
        return ("k", "b", 0) if x < self.merge_x else self.acceleration_lane

    def _lane_frame(self) -> tuple[float, float, float]:
        """(lateral offset from the lateral target lane, right positive [m], its heading minus the ego's [rad], its
        curvature at the ego, right positive [1/m])."""
        ego = self.vehicle
        target = self.lateral_target_lane()
        # Read by observation, control error, alignment, off-road test and reward: computed once per step.
        key = (self.time, float(ego.position[0]), float(ego.position[1]), float(ego.heading), target)
        if self._lane_frame_cache is not None and self._lane_frame_cache[0] == key:
            return self._lane_frame_cache[1]
        lane = self.road.network.get_lane(target)
        s, lateral = lane.local_coordinates(ego.position)
        heading = lane.heading_at(s) - ego.heading
        curvature = (lane.heading_at(s + CURVATURE_STEP) - lane.heading_at(s - CURVATURE_STEP)) / (2 * CURVATURE_STEP)
        frame = float(lateral), float(np.arctan2(np.sin(heading), np.cos(heading))), float(curvature)
        self._lane_frame_cache = (key, frame)
        return frame

    def control_error(self) -> tuple[np.ndarray, np.ndarray]:
        """Δs = [lateral offset (rightward, m), lateral speed error (m/s), ``RampMerge-v1``'s two channels] and its rate."""
        ego = self.vehicle
        lateral, heading_error, curvature = self._lane_frame()
        beta = np.arctan(0.5 * np.tan(ego.action["steering"]))
        lateral_rate = -ego.speed * np.sin(-heading_error + beta)  # Frenet: ḋ = v sin(ψ − ψ_lane + β)
        heading_rate = -ego.yaw_rate + ego.speed * np.cos(heading_error - beta) * curvature  # the lane turns under the ego
        # d/dt [v sin h] = v' sin h + v cos h h'
        speed_rate = self._last["long_acc"] * np.sin(heading_error) + ego.speed * np.cos(heading_error) * heading_rate
        longitudinal, longitudinal_rate = super().control_error()
        error = np.concatenate([[-lateral, ego.speed * np.sin(heading_error)], longitudinal])
        rate = np.concatenate([[lateral_rate, speed_rate], longitudinal_rate])
        return error, rate

    # ------------------------------------------------------------------------------------------ task
    def _update_task(self) -> None:
        super()._update_task()
        self.vehicle.target_lane_index = self.lateral_target_lane()

    def _aligned(self) -> bool:
        lateral, heading_error, _ = self._lane_frame()
        return abs(lateral) <= 0.5 and abs(heading_error) <= self.config["success_heading_tolerance"]

    def _settled_in_lane(self) -> bool:
        return self._aligned()

    def _offroad(self) -> bool:
        ego = self.vehicle
        if not self.merge_commanded:
            return abs(self._lane_frame()[0]) > LANE_WIDTH / 2
        rightmost = self.config["lanes_count"] if ego.position[0] < self.lane_end_x else self.main_lane[2]  # lane ids
        return not -LANE_WIDTH / 2 <= ego.position[1] <= (rightmost + 0.5) * LANE_WIDTH

    def _termination(self) -> tuple[bool, bool, str]:
        if not self.vehicle.crashed and self._offroad():
            return True, False, "offroad"
        return super()._termination()

    def _reward_terms(self) -> dict[str, float]:
        slot = self.slot_distances() if self.config["safety_feature"] == "slot_deviation" else None
        return ramp_merge_joint_reward(
            gap_distances=ramp_merge_gap_features(self.gap_distances(), slot),
            lateral_deviation=self._lane_frame()[0],
            acceleration=self.action_type.last_acceleration,
            yaw_acceleration=self.action_type.last_yaw_acceleration,
            yaw_rate=self.vehicle.yaw_rate,
            dt=self.dt,
            weights=self.config["reward_weights"],
        )

    def _ego_values(self) -> dict[str, float]:
        _, heading_error, curvature = self._lane_frame()
        return {
            **super()._ego_values(),
            "lane_heading_error": heading_error,
            "lane_curvature": -curvature,
            "yaw_rate": -self.vehicle.yaw_rate,
            "yaw_acceleration": -self.action_type.last_yaw_acceleration,
            "acceleration": self.action_type.last_acceleration,
        }
