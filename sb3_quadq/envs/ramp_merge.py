"""``RampMerge-v1``: the paper's ramp-merge task (§4.2, §5.1), learned longitudinal control.

Road (x along the highway): ``lanes_count`` = 2 main lanes from x = 0 to the exit; an on-ramp whose straight part
starts at x = 0 and converges (sine curve, 80 m) into an acceleration lane to the right of the rightmost lane. The
acceleration lane starts at the merge point x_m = ``ego_start`` + ``merge_distance`` (30 + 150 m) and is
``acceleration_lane_length`` = 100 m long. The main road continues 120 m past its end. Only the ego uses the ramp.

Action: longitudinal acceleration a_lg in ``acceleration_range`` = [-4.5, 2.5] m/s²; the ego cannot reverse.
Lateral control follows the centre of the ego's target lane (ramp, then acceleration lane, then, once merged, the
rightmost main lane).

Gap selection (the higher-level module of §4): the target gap is a pair (lead, lag) of consecutive vehicles in the
rightmost main lane (either end may be open). At reset the module picks the gap whose centre, extrapolated at
constant speeds to the ego's estimated arrival at the first third of the acceleration lane (ETA: the distance at
the mean of the ego's and the traffic's speed), is closest to that point, among gaps long enough to take the ego
with ``min_safe_gap`` + ``safe_time_gap`` x the lag's speed on both sides. It re-selects (``gap_reselection``)
only when the gap ceases to exist (``"gone"``: its lead or lag left the lane, a vehicle entered it, or it closed
below that length), not because the ego is too slow or too fast for it. The merge must be commanded within
``merge_deadline_margin`` = 3 s of the ETA (each re-selection sets a new deadline), else the episode ends
(``"missed_gap"``). The merge is commanded (lateral controller switched to the main lane) once the ego is on the
acceleration lane inside the gap with bumper gaps of at least ``min_safe_gap`` + ``safe_time_gap`` x the
follower's speed; after that the gap is fixed.

Control error (eq. 6), positive = accelerate: ``[position error to the target slot / 10 m, speed error to it [m/s]]``,
both along the road (the ego's speed component along x). The slot is the gap centre (or ``open_gap_distance``
behind an open-ended gap's lead / ahead of its lag) moving at the mean speed of the gap's vehicles.

Safe merge: from the merge command until ``settle_time`` = 3 s after the ego is aligned with the main lane (within
0.5 m of its centre), the bumper gaps to the main-lane vehicles ahead of and behind the ego stay at least
``min_safe_gap`` = 2 m and their time-to-collision at least ``success_min_ttc`` = 1.5 s, else ``"unsafe_merge"``;
the follower never brakes harder than ``max_forced_braking`` = 3 m/s² where its IDM behind the ego's leader would
not (the braking the ego forces on it), else ``"forced_braking"``; at alignment the follower closes in at most
``max_closing_speed`` = 5 m/s if it is within ``closing_speed_headway`` = 6 s of the ego (time headway), else
``"unsafe_merge"``. The episode ends at the first violation, or with
``"success"`` at the end of the settle period (all terminated). Other ends: ``"collision"``; ``"merge_failed"`` when
the ego's front reaches the end of the acceleration lane before merging; ``"timeout"`` after ``duration`` seconds
(truncated). Every failure costs -100 (``<reason>_penalty``; timeout -50).

``RampMerge-v0`` (:class:`RampMergeV0Env`) is the first version as a preset of the same code (its
``DEFAULT_OVERRIDES``): gaps re-selected whenever infeasible for the ego, no deadline, success at the instant of
alignment with 2 m gaps, Table 1's plain Σ|Δd_lng|, no ``to_deadline`` feature.

Why v1's rules are what they are (a do-nothing policy passes v0), the reference controllers' measured success and
returns on both versions, and what the discount does to this task: docs/environments.md, "Ramp merge".
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np
from highway_env.road.lane import LineType, SineLane, StraightLane
from highway_env.road.road import RoadNetwork

from sb3_quadq.envs.base import DrivingTaskEnv
from sb3_quadq.envs.config import Key, check_acceleration_range, weights_key
from sb3_quadq.envs.observation import VEHICLE_FEATURES, vehicle_slot
from sb3_quadq.envs.rewards import RAMP_MERGE_WEIGHTS, ramp_merge_gap_features, ramp_merge_reward
from sb3_quadq.envs.road import FastRoad
from sb3_quadq.envs.traffic import KMH
from sb3_quadq.envs.vehicles import LongitudinalAccelerationAction, MergingVehicle

LANE_WIDTH = 4.0
SPEED_LIMIT = 40.0  # [m/s]
CONVERGE_LENGTH = 80.0  # [m] sine part of the ramp
RAMP_OFFSET = 6.5  # [m] lateral distance of the straight ramp from the acceleration lane
EXIT_LENGTH = 120.0  # [m] main road after the acceleration lane
POSITION_SCALE = 10.0  # [m] unit of the position error channel

_SLOTS = ("gap_lead", "gap_lag", "own_front", "lead_front", "lag_rear")
#: Ends other than success and timeout, each with a ``<reason>_penalty`` config key.
FAILURES = ("collision", "merge_failed", "missed_gap", "unsafe_merge", "forced_braking")


class RampMergeEnv(DrivingTaskEnv):
    """Merge from an on-ramp into a gap of the rightmost lane, the RL action being the longitudinal acceleration.

    :param config: config overrides (see ``default_config`` and the module docstring)
    :param render_mode: ``None``, ``"human"`` or ``"rgb_array"``
    """

    #: ``"observation"`` entries: (name, scale, meaning); the value is quantity / scale (left positive laterally).
    FEATURES = (
        ("speed", 30.0, "ego speed [m/s]"),
        ("long_acc", 3.0, "ego longitudinal acceleration over the last step [m/s²]"),
        ("lateral", LANE_WIDTH, "ego lateral offset from its target-lane centre, left positive [m]"),
        ("heading", 0.2, "ego heading relative to the main road, left positive [rad]"),
        ("to_merge_point", 150.0, "distance to the start of the acceleration lane (negative past it) [m]"),
        ("to_lane_end", 250.0, "distance to the end of the acceleration lane [m]"),
        ("merge_commanded", 1.0, "1 once the merge is commanded"),
        ("on_main_lane", 1.0, "1 when the ego is on the main lane"),
        ("to_deadline", 10.0, "time left until the merge deadline, 0 once commanded [s]"),
        *(
            (f"{slot}_{name}", scale, f"{slot.replace('_', ' ')} vehicle: {doc}")
            for slot in _SLOTS
            for name, scale, doc in VEHICLE_FEATURES
        ),
    )
    N_EGO_FEATURES = 9
    TASK = "ramp_merge"
    CONTROL_ERROR_CHANNELS = ("position_error [10 m]", "speed_error [m/s]")
    JERK_AXIS = "longitudinal"
    TASK_SCHEMA: ClassVar[dict] = {
        "lanes_count": Key("int", 1, 5, default=2),
        "ego_start": Key("float", 0.0, 100.0, default=30.0),  # [m] ego x on the ramp
        "merge_distance": Key("float", 90.0, 1000.0, default=150.0),  # [m] from the ego start to the merge point (paper §5.1)
        "acceleration_lane_length": Key("float", 30.0, 500.0, default=100.0),  # [m]
        "acceleration_range": Key("interval", -10.0, 10.0, default=[-4.5, 2.5]),  # [m/s²] (paper §4.2)
        "min_safe_gap": Key("float", 0.0, 50.0, default=2.0),  # [m] smallest bumper gap for merging and success
        # [s] added time gap x follower speed for gap choice and the merge command
        "safe_time_gap": Key("float", 0.0, 5.0, default=0.5),
        # [m] target slot distance from the only vehicle of an open-ended gap
        "open_gap_distance": Key("float", 5.0, 200.0, default=40.0),
        # re-select only when the gap ceases to exist
        "gap_reselection": Key("choice", choices=("gone", "infeasible"), default="gone"),
        # [s] after the selection's ETA; None: no deadline
        "merge_deadline_margin": Key("float_or_none", 0.0, 600.0, default=3.0),
        "settle_time": Key("float", 0.0, 20.0, default=3.0),  # [s] the merge window goes on this long after alignment
        # [s] to the main-lane vehicles ahead and behind, over the window
        "success_min_ttc": Key("float", 0.0, 20.0, default=1.5),
        # [m/s²] braking the ego may force on its follower; None: not checked
        "max_forced_braking": Key("float_or_none", 0.0, 20.0, default=3.0),
        # [m/s] of the follower at alignment; None: not checked
        "max_closing_speed": Key("float_or_none", 0.0, 50.0, default=5.0),
        # [s] ... when the follower is closer than this time headway
        "closing_speed_headway": Key("float", 0.0, 60.0, default=6.0),
        # f_s1 argument (rewards.ramp_merge_gap_features)
        "safety_feature": Key("choice", choices=("slot_deviation", "gap_distance"), default="slot_deviation"),
        "reward_weights": weights_key(RAMP_MERGE_WEIGHTS),
        **{f"{reason}_penalty": Key("float", -1e6, 0.0, default=-100.0) for reason in FAILURES},
        "timeout_penalty": Key("float", -1e6, 0.0, default=-50.0),
    }

    def _check_task_config(self, config: dict) -> None:
        check_acceleration_range(config)

    def _make_action_type(self) -> LongitudinalAccelerationAction:
        return LongitudinalAccelerationAction(self, *self.config["acceleration_range"])

    # ---------------------------------------------------------------------------------------------- scene
    @property
    def merge_x(self) -> float:
        return self.config["ego_start"] + self.config["merge_distance"]

    @property
    def lane_end_x(self) -> float:
        return self.merge_x + self.config["acceleration_lane_length"]

    def _make_road(self) -> RoadNetwork:
        n = self.config["lanes_count"]
        x_m, x_e = self.merge_x, self.lane_end_x
        c, s, no = LineType.CONTINUOUS_LINE, LineType.STRIPED, LineType.NONE
        net = RoadNetwork()
        for i in range(n):
            y = i * LANE_WIDTH
            left = c if i == 0 else s
            right = c if i == n - 1 else no
            net.add_lane("a", "b", StraightLane([0, y], [x_m, y], line_types=[left, right], speed_limit=SPEED_LIMIT))
            merge_right = s if i == n - 1 else no
            net.add_lane("b", "c", StraightLane([x_m, y], [x_e, y], line_types=[left, merge_right], speed_limit=SPEED_LIMIT))
            net.add_lane(
                "c", "d", StraightLane([x_e, y], [x_e + EXIT_LENGTH, y], line_types=[left, right], speed_limit=SPEED_LIMIT)
            )
        y_acc = n * LANE_WIDTH
        x_k = x_m - CONVERGE_LENGTH
        amplitude = RAMP_OFFSET / 2
        ramp = StraightLane(
            [0, y_acc + RAMP_OFFSET], [x_k, y_acc + RAMP_OFFSET], line_types=[c, c], forbidden=True, speed_limit=SPEED_LIMIT
        )
        converge = SineLane(
            [x_k, y_acc + amplitude], [x_m, y_acc + amplitude], amplitude, np.pi / CONVERGE_LENGTH, np.pi / 2,
            line_types=[c, c], forbidden=True, speed_limit=SPEED_LIMIT,
        )  # fmt: skip
        acceleration_lane = StraightLane(
            [x_m, y_acc], [x_e, y_acc], line_types=[no, c], forbidden=True, speed_limit=SPEED_LIMIT
        )
        net.add_lane("j", "k", ramp)
        net.add_lane("k", "b", converge)
        net.add_lane("b", "c", acceleration_lane)
        return net

    def _reset(self) -> None:
        n = self.config["lanes_count"]
        network = self._make_road()
        self.road = FastRoad(network, self.np_random, record_history=self.config["show_trajectories"])
        self.main_lane = ("b", "c", n - 1)
        self.acceleration_lane = ("b", "c", n)
        self.spawner = self._make_spawner([("a", "b", i) for i in range(n)], exit_x=self.lane_end_x + EXIT_LENGTH)
        self.spawner.populate(self.road, self.np_random)
        ramp = network.get_lane(("j", "k", 0))
        speed = float(self.np_random.uniform(*self.config["initial_speed_kmh"])) * KMH
        ego = self._make_ego(ramp.position(self.config["ego_start"], 0.0), speed)
        self.road.vehicles.insert(0, ego)
        self.road.invalidate()
        self.vehicle = ego
        self.start_lateral_y = float(ramp.position(0.0, 0.0)[1])
        self.merge_commanded = False
        self.merged = False
        self.aligned_time = np.nan
        self.failure = ""
        self.success = False
        self.gap: tuple = (None, None)
        self.merge_deadline = np.inf
        self.gap_reselections = 0
        self._select_gap()
        self.gap_reselections = 0
        self._start_episode()

    def _make_ego(self, position: np.ndarray, speed: float) -> MergingVehicle:
        return MergingVehicle(self.road, position, 0.0, speed)

    # ------------------------------------------------------------------------------------------ gap selection
    def _main_lane_vehicles(self) -> list:
        _, vehicles = self.road.vehicles_on_line(self.main_lane)
        return [v for v in vehicles if v is not self.vehicle]

    def _required_gap(self, follower_speed: float) -> float:
        return self.config["min_safe_gap"] + self.config["safe_time_gap"] * follower_speed

    def _long_enough(self, lead_x: float, lag_x: float, lag_speed: float) -> bool:
        """Room between the lead's and the lag's centres for the ego with the required gap on both sides."""
        return lead_x - lag_x - self.vehicle.LENGTH >= self.vehicle.LENGTH + 2 * self._required_gap(lag_speed)

    def _select_gap(self) -> None:
        """Pick the gap closest to the ego's arrival point and set the merge deadline (see the module docstring)."""
        ego, vehicles = self.vehicle, self._main_lane_vehicles()
        aim_x = self.merge_x + self.config["acceleration_lane_length"] / 3
        mean_speed = float(np.mean([v.speed for v in vehicles])) if vehicles else ego.speed
        arrival = max(aim_x - ego.position[0], 0.0) / max(0.5 * (ego.speed + mean_speed), 5.0)  # the ETA [s]
        candidates = list(zip([None, *vehicles], [*vehicles, None], strict=True))  # (lag, lead) pairs, rear to front
        best, best_cost = (None, None), np.inf
        for lag, lead in candidates:
            lead_x = lead.position[0] + lead.speed * arrival if lead else np.inf
            lag_x = lag.position[0] + lag.speed * arrival if lag else -np.inf
            if lead and lag and not self._long_enough(lead_x, lag_x, lag.speed):
                continue
            centre = self._slot_x(lead_x if lead else None, lag_x if lag else None, aim_x)
            if abs(centre - aim_x) < best_cost:
                best, best_cost = (lead, lag), abs(centre - aim_x)
        self.gap = best
        self.gap_reselections += 1
        margin = self.config["merge_deadline_margin"]
        self.merge_deadline = self.time + arrival + margin if margin is not None else np.inf

    def _slot_x(self, lead_x: float | None, lag_x: float | None, default: float) -> float:
        if lead_x is not None and lag_x is not None:
            return 0.5 * (lead_x + lag_x)
        if lead_x is not None:
            return lead_x - self.config["open_gap_distance"]
        if lag_x is not None:
            return lag_x + self.config["open_gap_distance"]
        return default

    def _gap_exists(self) -> bool:
        """The gap's vehicles are still consecutive in the main lane, with room for the ego between them."""
        lead, lag = self.gap
        vehicles = self._main_lane_vehicles()
        ids = [id(v) for v in vehicles]
        i_lead = ids.index(id(lead)) if lead is not None and id(lead) in ids else None
        i_lag = ids.index(id(lag)) if lag is not None and id(lag) in ids else None
        if (lead is not None and i_lead is None) or (lag is not None and i_lag is None):
            return False  # left the lane or the road
        expected_lead = 0 if lag is None else i_lag + 1
        if (lead is None and expected_lead != len(vehicles)) or (lead is not None and i_lead != expected_lead):
            return False  # someone entered the gap
        return lead is None or lag is None or self._long_enough(lead.position[0], lag.position[0], lag.speed)

    def _gap_feasible(self) -> bool:
        """``RampMerge-v0``'s rule: the gap also stops being a target once its lag is past the acceleration lane."""
        lag = self.gap[1]
        return self._gap_exists() and not (lag is not None and lag.position[0] > self.lane_end_x)

    def _in_gap_safely(self) -> bool:
        """The ego is alongside the gap with the required bumper gaps to its lead and lag (merge command)."""
        ego = self.vehicle
        lead, lag = self.gap
        if lead is not None and lead.position[0] - ego.position[0] - ego.LENGTH < self._required_gap(ego.speed):
            return False
        return not (lag is not None and ego.position[0] - lag.position[0] - ego.LENGTH < self._required_gap(lag.speed))

    # ----------------------------------------------------------------------------------------------- task
    def _update_task(self) -> None:
        ego = self.vehicle
        if not self.merge_commanded:
            keep = self._gap_exists() if self.config["gap_reselection"] == "gone" else self._gap_feasible()
            if not keep:
                self._select_gap()
            if tuple(ego.lane_index) == self.acceleration_lane:
                self.road.ego_intent = (ego, self.main_lane)  # lagging drivers see the ego alongside
                if self._in_gap_safely():
                    self.merge_commanded = True
                    ego.target_lane_index = self.main_lane
        if not self.merge_commanded or ego.crashed or self.failure:
            return
        on_main = self.road.line_of.get(tuple(ego.lane_index)) == self.road.line_of[self.main_lane]
        if on_main and not self.merged and self._aligned():
            self.merged, self.aligned_time = True, self.time
            self.road.ego_intent = None
        self.failure = self._merge_violation()
        settled = self.time - self.aligned_time >= self.config["settle_time"] - 1e-9
        self.success = not self.failure and self.merged and settled and self._settled_in_lane()
        if self.success:
            self.metrics.completion_time = self.aligned_time

    def _aligned(self) -> bool:
        """Aligned with the main lane: the ego's centre within 0.5 m of its centre line (called on the main lane)."""
        return abs(self.vehicle.lane.local_coordinates(self.vehicle.position)[1]) <= 0.5

    def _settled_in_lane(self) -> bool:
        """Whether the ego is still in the main lane at the end of the window (the lane-centre controller keeps it)."""
        return True

    def _merge_violation(self) -> str:
        """The first safe-merge condition the window breaks this step (``""``: none), see the module docstring."""
        ego, config = self.vehicle, self.config
        front, rear = self.road.neighbour_vehicles(ego, self.main_lane)
        for lead, follower in ((front, ego), (ego, rear)):
            if lead is None or follower is None:
                continue
            gap = self.bumper_gap(lead, follower)
            closing = follower.speed - lead.speed
            if gap < config["min_safe_gap"] or (closing > 0 and gap < config["success_min_ttc"] * closing):
                return "unsafe_merge"
        if rear is None:
            return ""
        limit = config["max_closing_speed"]
        # A follower far back has time to adapt.
        near = self.bumper_gap(ego, rear) < config["closing_speed_headway"] * rear.speed
        if limit is not None and self.time == self.aligned_time and near and rear.speed - ego.speed > limit:
            return "unsafe_merge"
        limit = config["max_forced_braking"]
        if limit is not None and rear.action["acceleration"] < -limit and rear.acceleration(rear, front) >= -limit:
            return "forced_braking"  # it brakes that hard behind the ego, not behind the ego's leader
        return ""

    def _slot(self) -> tuple[float, float, float]:
        """Target slot position [m], speed [m/s] and acceleration [m/s²] along the main road."""
        lead, lag = self.gap
        present = [v for v in (lead, lag) if v is not None]
        ego = self.vehicle
        x = self._slot_x(lead.position[0] if lead else None, lag.position[0] if lag else None, ego.position[0])
        if not present:
            return x, self._ego_vx(), ego.action["acceleration"]
        speed = float(np.mean([v.speed for v in present]))
        acc = float(np.mean([v.action["acceleration"] for v in present]))
        return x, speed, acc

    def _ego_vx(self) -> float:
        """The ego's speed along the road [m/s]."""
        return float(self.vehicle.speed * np.cos(self.vehicle.heading))

    def control_error(self) -> tuple[np.ndarray, np.ndarray]:
        """Δs = [position error to the target slot (10 m), speed error (m/s)] and its rate; positive = accelerate."""
        ego = self.vehicle
        x, speed, acc = self._slot()
        speed_error = speed - self._ego_vx()
        error = np.array([(x - ego.position[0]) / POSITION_SCALE, speed_error])
        rate = np.array([speed_error / POSITION_SCALE, acc - ego.action["acceleration"]])
        return error, rate

    def gap_distances(self) -> list[float]:
        """Δd_lng [m]: longitudinal distances from the ego to the target gap's existing lead and lag."""
        return [v.position[0] - self.vehicle.position[0] for v in self.gap if v is not None]

    def slot_distances(self) -> list[float]:
        """Δd*_lng [m]: the same distances from the target slot instead of the ego."""
        slot_x = self._slot()[0]
        return [v.position[0] - slot_x for v in self.gap if v is not None]

    def _reward_terms(self) -> dict[str, float]:
        slot = self.slot_distances() if self.config["safety_feature"] == "slot_deviation" else None
        features = ramp_merge_gap_features(self.gap_distances(), slot)
        return ramp_merge_reward(features, self.action_type.last_acceleration, self.dt, self.config["reward_weights"])

    def _termination(self) -> tuple[bool, bool, str]:
        ego = self.vehicle
        if ego.crashed:
            return True, False, "collision"
        if self.failure:
            return True, False, self.failure
        if self.success:
            return True, False, "success"
        if tuple(ego.lane_index) == self.acceleration_lane and ego.position[0] + ego.LENGTH / 2 >= self.lane_end_x:
            return True, False, "merge_failed"
        if not self.merge_commanded and self.time > self.merge_deadline + 1e-9:
            return True, False, "missed_gap"
        if ego.position[0] >= self.lane_end_x + EXIT_LENGTH - ego.LENGTH:
            return True, False, "merge_failed"
        if self.time >= self.config["duration"] - 1e-9:
            return False, True, "timeout"
        return False, False, ""

    def _command(self) -> float:
        return float(self.merge_commanded)

    # -------------------------------------------------------------------------------------------- observation
    def _ego_values(self) -> dict[str, float]:
        """The ego's ``FEATURES`` entries by name, unscaled (a preset's ``FEATURES`` may leave some out)."""
        ego = self.vehicle
        _, lateral = self.road.network.get_lane(ego.target_lane_index).local_coordinates(ego.position)
        on_main = self.road.line_of.get(tuple(ego.lane_index)) == self.road.line_of[self.main_lane]
        return {
            "speed": ego.speed,
            "long_acc": self._last["long_acc"],
            "lateral": -lateral,
            "heading": -ego.heading,
            "to_merge_point": self.merge_x - ego.position[0],
            "to_lane_end": self.lane_end_x - ego.position[0],
            "merge_commanded": float(self.merge_commanded),
            "on_main_lane": float(on_main),
            "to_deadline": 0.0 if self.merge_commanded else min(self.merge_deadline - self.time, 1e3),
        }

    def observation_vector(self) -> np.ndarray:
        ego, values = self.vehicle, self._ego_values()
        features = [values[name] / scale for name, scale, _ in self.FEATURES[: self.N_EGO_FEATURES]]
        lead, lag = self.gap
        own_front, _ = self.road.neighbour_vehicles(ego, ego.lane_index)
        lead_front = self.road.neighbour_vehicles(lead, self.main_lane)[0] if lead is not None else None
        lag_rear = self.road.neighbour_vehicles(lag, self.main_lane)[1] if lag is not None else None
        for other, absent in ((lead, 100.0), (lag, -100.0), (own_front, 100.0), (lead_front, 100.0), (lag_rear, -100.0)):
            features += vehicle_slot(ego, other, absent)
        return np.array(features)

    def _record_gaps(self) -> None:
        """Own-lane leader and follower; from the merge command on, those of the main lane that the ego moves into."""
        ego = self.vehicle
        lane = self.main_lane if self.merge_commanded else ego.lane_index
        front, rear = self.road.neighbour_vehicles(ego, lane)
        for a, b in ((front, ego), (ego, rear)):
            if a is not None and b is not None and a.position[0] - b.position[0] >= (a.LENGTH + b.LENGTH) / 2:
                self._record_pair_gap(a, b)


class RampMergeV0Env(RampMergeEnv):
    """``RampMerge-v0``: the first version of the task, a preset of :class:`RampMergeEnv`'s config.

    The gap is re-selected whenever it is infeasible for the ego (also when the ego is too slow for it), there is no
    merge deadline, success is tested at the instant of alignment (bumper gaps >= 2 m, no TTC, closing-speed or
    braking check) and f_s1 is Table 1's plain |Δd_lng|; no ``to_deadline`` feature. Keep it only to reproduce
    results made on it (docs/environments.md: a do-nothing policy passes it).
    """

    FEATURES = tuple(f for f in RampMergeEnv.FEATURES if f[0] != "to_deadline")
    N_EGO_FEATURES = RampMergeEnv.N_EGO_FEATURES - 1
    #: The first version's values of v1's keys (the rest are v1's defaults).
    DEFAULT_OVERRIDES: ClassVar[dict] = {
        "gap_reselection": "infeasible",
        "merge_deadline_margin": None,
        "settle_time": 0.0,
        "success_min_ttc": 0.0,
        "max_forced_braking": None,
        "max_closing_speed": None,
        "safety_feature": "gap_distance",
    }
