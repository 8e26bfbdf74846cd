"""``LaneChangeJoint-v0``: the lane change with both directions learned, ``[yaw acceleration, acceleration]``.

The paper (§4, §6) learns one direction at a time; this is ``LaneChange-v0`` (same road, traffic, decision module,
lateral control error, success test) with the adapted IDM replaced by the agent's longitudinal acceleration a_lg in
``acceleration_range`` = [-4.5, 2.5] m/s² (the merge's bounds). The ego cannot reverse.

Longitudinal reference (an ACC's constant time gap): the effective leader is the nearer of the leaders in the ego's
lane and, once commanded, in the target lane (as the IDM of ``LaneChange-v0`` brakes for both); the safe headway is
d* = ``headway_min_gap`` + v·``headway_time`` (2 m + v·1.5 s) and the reference speed
v_ref = min(v0, v_lead + (g − d*)/``headway_relaxation``) with v0 the ego's desired speed, g the bumper gap and
``headway_relaxation`` = 4 s (v0 on a free road). v_ref is continuous as a leader appears far ahead.

Control error (eq. 6), four channels, positive = positive action on the channel's axis; channels 0–1 feed the yaw
acceleration and 2–3 the acceleration (``pid_error_to_action`` = [[1, 1, 0, 0], [0, 0, 1, 1]], QuadQ's default for
four channels and two actions):
``[lateral offset to the target-lane centre [m], lateral speed error [m/s], speed error v_ref − v [m/s],
headway error min(g − d*, 0) / 10 m]``.

Episode end: ``LaneChange-v0``'s, with "settled" also asking |v_ref − v| ≤ ``success_speed_tolerance`` = 2 m/s
over the settle time, and a failure ``"unsafe_headway"`` when the bumper gap to the effective leader falls below
``min_safe_gap`` = 2 m or its time-to-collision below ``success_min_ttc`` = 1.5 s. Reward:
:func:`sb3_quadq.envs.rewards.lane_change_joint_reward` (both columns of Table 1 and a speed term); terminal penalties
ten times ``LaneChange-v0``'s (collision, offroad, unsafe_headway -200, timeout -100), since the longitudinal terms
make a good episode cost about 120 and an early end must not pay better (docs/environments.md).
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from sb3_quadq.envs.config import Key, check_acceleration_range, weights_key
from sb3_quadq.envs.lane_change import LaneChangeEnv
from sb3_quadq.envs.rewards import LANE_CHANGE_JOINT_WEIGHTS, lane_change_joint_reward
from sb3_quadq.envs.vehicles import JointAccelerationAction

HEADWAY_SCALE = 10.0  # [m] unit of the headway channel
LEADER_RANGE = 100.0  # [m] leader_gap feature of a free road


class LaneChangeJointEnv(LaneChangeEnv):
    """Lane change on a three-lane highway, the RL action being ``[yaw acceleration, longitudinal acceleration]``.

    :param config: config overrides (see ``default_config`` and the module docstring)
    :param render_mode: ``None``, ``"human"`` or ``"rgb_array"``
    """

    FEATURES = (
        *LaneChangeEnv.FEATURES,
        ("acceleration", 3.0, "last applied longitudinal acceleration [m/s²]"),
        ("desired_speed", 30.0, "the ego's desired speed v0 [m/s]"),
        ("reference_speed", 30.0, "v_ref, the speed the headway allows, at most v0 [m/s]"),
        ("leader_gap", 50.0, "bumper gap to the effective leader, 100 m if none [m]"),
        ("leader_dv", 10.0, "effective leader's speed minus the ego's, 0 if none [m/s]"),
    )
    TASK = "lane_change_joint"
    _leader_cache: tuple | None = None  # (the step's key, (leader, gap)): read by observation, reward, termination
    CONTROL_ERROR_CHANNELS = (
        *LaneChangeEnv.CONTROL_ERROR_CHANNELS,
        "speed_error [m/s]",
        "headway_error [10 m]",
    )
    TASK_SCHEMA: ClassVar[dict] = {
        **LaneChangeEnv.TASK_SCHEMA,
        "acceleration_range": Key("interval", -10.0, 10.0, default=[-4.5, 2.5]),  # [m/s²] (the merge's bounds)
        "headway_min_gap": Key("float", 0.0, 50.0, default=2.0),  # [m] s0 of the safe headway d*
        "headway_time": Key("float", 0.1, 5.0, default=1.5),  # [s] T_h of d*
        "headway_relaxation": Key("float", 0.5, 60.0, default=4.0),  # [s] time to close a headway error in v_ref
        "success_speed_tolerance": Key("float", 0.1, 30.0, default=2.0),  # [m/s] |v_ref - v| while settled
        "min_safe_gap": Key("float", 0.0, 50.0, default=2.0),  # [m] smallest bumper gap to the effective leader
        "success_min_ttc": Key("float", 0.0, 20.0, default=1.5),  # [s] smallest TTC to it
        "reward_weights": weights_key(LANE_CHANGE_JOINT_WEIGHTS),
        # Ten times LaneChange-v0's: the longitudinal terms make a good episode cost about 120, so at -20 / -10
        # driving off the road in the first second (about -60 in all) paid better than the scripted PD (-121).
        **{f"{end}_penalty": Key("float", -1e6, 0.0, default=-200.0) for end in ("collision", "offroad", "unsafe_headway")},
        "timeout_penalty": Key("float", -1e6, 0.0, default=-100.0),
    }

    def _check_task_config(self, config: dict) -> None:
        super()._check_task_config(config)
        check_acceleration_range(config)

    def _make_action_type(self) -> JointAccelerationAction:
        return JointAccelerationAction.from_config(self)

    def _reset(self) -> None:
        self._leader_cache = None
        super()._reset()

    # ---------------------------------------------------------------------------------- longitudinal reference
    def leader(self):
        """The effective leader (nearest of the own lane's and, once commanded, the target lane's) and its bumper gap."""
        ego = self.vehicle
        key = (self.time, float(ego.position[0]), float(ego.position[1]), ego.lane_index, self.target_lane)
        if self._leader_cache is not None and self._leader_cache[0] == key:
            return self._leader_cache[1]
        lanes = {ego.lane_index[2], self.target_lane} if self.command != 0 else {ego.lane_index[2]}
        best = (None, np.inf)
        x_ego = self._road_position(ego)[0]
        for lane_id in sorted(lanes):
            front, _ = self.road.neighbour_vehicles(ego, ("a", "b", lane_id))
            if front is None:
                continue
            gap = self._road_position(front)[0] - x_ego - (front.LENGTH + ego.LENGTH) / 2
            if gap < best[1]:
                best = (front, gap)
        self._leader_cache = (key, best)
        return best

    def safe_headway(self) -> float:
        """d* = s0 + v·T_h [m]."""
        return self.config["headway_min_gap"] + self.vehicle.speed * self.config["headway_time"]

    def _reference(self) -> tuple[float, float, bool]:
        """(v_ref [m/s], its time derivative [m/s²], whether the leader sets it)."""
        ego = self.vehicle
        front, gap = self.leader()
        if front is None:
            return ego.target_speed, 0.0, False
        tau, lead_speed = self.config["headway_relaxation"], getattr(front, "speed", 0.0)
        following = lead_speed + (gap - self.safe_headway()) / tau
        if following >= ego.target_speed:
            return ego.target_speed, 0.0, False
        if following <= 0.0:
            return 0.0, 0.0, True
        gap_rate = lead_speed - ego.speed - self.config["headway_time"] * ego.action["acceleration"]  # d(g - d*)/dt
        return following, getattr(front, "action", {}).get("acceleration", 0.0) + gap_rate / tau, True

    def speed_error(self) -> float:
        """v_ref − v [m/s]."""
        return self._reference()[0] - self.vehicle.speed

    def headway_shortfall(self) -> float:
        """d* − g when the ego is inside the safe headway of its effective leader, else 0 [m]."""
        front, gap = self.leader()
        return max(self.safe_headway() - gap, 0.0) if front is not None else 0.0

    def control_error(self) -> tuple[np.ndarray, np.ndarray]:
        """Δs = [``LaneChange-v0``'s two lateral channels, speed error [m/s], headway error [10 m]] and its rate."""
        lateral, lateral_rate = super().control_error()
        ego = self.vehicle
        v_ref, v_ref_rate, _ = self._reference()
        acceleration = ego.action["acceleration"]
        front, gap = self.leader()
        inside = front is not None and gap < self.safe_headway()
        headway_rate = 0.0
        if inside:
            headway_rate = (front.speed - ego.speed - self.config["headway_time"] * acceleration) / HEADWAY_SCALE
        error = [v_ref - ego.speed, -self.headway_shortfall() / HEADWAY_SCALE]
        rate = [v_ref_rate - acceleration, headway_rate]
        return np.concatenate([lateral, error]), np.concatenate([lateral_rate, rate])

    # ------------------------------------------------------------------------------------------ task
    def _settled_longitudinally(self) -> bool:
        return abs(self.speed_error()) <= self.config["success_speed_tolerance"]

    def _unsafe_headway(self) -> bool:
        front, gap = self.leader()
        if front is None:
            return False
        closing = self.vehicle.speed - getattr(front, "speed", 0.0)
        return gap < self.config["min_safe_gap"] or (closing > 0 and gap < self.config["success_min_ttc"] * closing)

    def _termination(self) -> tuple[bool, bool, str]:
        terminated, truncated, reason = super()._termination()
        if reason in ("collision", "offroad"):
            return terminated, truncated, reason
        if self._unsafe_headway():
            return True, False, "unsafe_headway"
        return terminated, truncated, reason

    def _reward_terms(self) -> dict[str, float]:
        ego = self.vehicle
        return lane_change_joint_reward(
            lateral_deviation=self._road_position(ego)[1] - self.lane_center_y(self.target_lane),
            yaw_acceleration=self.action_type.last_yaw_acceleration,
            yaw_rate=ego.yaw_rate,
            headway_shortfall=self.headway_shortfall(),
            acceleration=self.action_type.last_acceleration,
            speed_error=self.speed_error(),
            dt=self.dt,
            weights=self.config["reward_weights"],
        )

    def observation_vector(self) -> np.ndarray:
        ego = self.vehicle
        front, gap = self.leader()
        values = [
            self.action_type.last_acceleration,
            ego.target_speed,
            self._reference()[0],
            min(gap, LEADER_RANGE) if front is not None else LEADER_RANGE,
            getattr(front, "speed", 0.0) - ego.speed if front is not None else 0.0,
        ]
        extra = [v / scale for v, (_, scale, _) in zip(values, self.FEATURES[-len(values) :], strict=True)]
        return np.concatenate([super().observation_vector(), extra])
