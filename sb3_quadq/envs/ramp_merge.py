"""``RampMerge-v0``: the paper's ramp-merge task (§4.2, §5.1), learned longitudinal control.

Road (x along the highway): ``lanes_count`` = 2 main lanes from x = 0 to the exit; an on-ramp whose straight part
starts at x = 0 and converges (sine curve, 80 m) into an acceleration lane to the right of the rightmost lane. The
acceleration lane starts at the merge point x_m = ``ego_start`` + ``merge_distance`` (30 + 150 m) and is
``acceleration_lane_length`` = 100 m long. The main road continues 120 m past its end. Only the ego uses the ramp.

Action: longitudinal acceleration a_lg in ``acceleration_range`` = [-4.5, 2.5] m/s²; the ego cannot reverse.
Lateral control follows the centre of the ego's target lane (ramp, then acceleration lane, then, once merged, the
rightmost main lane).

Gap selection (the higher-level module of §4): the target gap is a pair (lead, lag) of consecutive vehicles in the
rightmost main lane (either end may be open). At reset, and again whenever the current gap becomes infeasible
before the merge is commanded, the module picks the gap whose centre, extrapolated at constant speeds to the time
the ego reaches the first third of the acceleration lane, is closest to that point, among gaps long enough to take
the ego with ``min_safe_gap`` + ``safe_time_gap`` x speed on both sides. A gap becomes infeasible when its lead or
lag leaves the lane, a vehicle enters it, it shrinks below that length, or its lag has passed the end of the
acceleration lane. The merge is commanded (lateral controller switched to the main lane) once the ego is on the
acceleration lane inside the gap with bumper gaps of at least ``min_safe_gap`` + ``safe_time_gap`` x the
follower's speed; after that the gap is fixed.

Control error (eq. 6), positive = accelerate: ``[position error to the target slot / 10 m, speed error to it [m/s]]``.
The slot is the gap centre (or ``open_gap_distance`` behind an open-ended gap's lead / ahead of its lag) moving at
the mean speed of the gap's vehicles.

Episode end: ``"success"`` when the merge is commanded, the ego is on the main lane within 0.5 m of its centre and
its bumper gaps to the vehicles ahead and behind are at least ``min_safe_gap`` (terminated); ``"collision"``;
``"merge_failed"`` when the ego's front reaches the end of the acceleration lane before merging (terminated);
``"timeout"`` after ``duration`` seconds (truncated). The safety term Σ|Δd_lng| equals the gap length once the ego
is inside the gap (about 1-2 per step with the paper's traffic), so the terminal penalties are larger than in the
lane change: ``collision_penalty`` = ``merge_failed_penalty`` = -100, ``timeout_penalty`` = -50.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np
from highway_env.road.lane import LineType, SineLane, StraightLane
from highway_env.road.road import RoadNetwork

from sb3_quadq.envs.base import DrivingTaskEnv
from sb3_quadq.envs.config import Key, weights_key
from sb3_quadq.envs.observation import VEHICLE_FEATURES, vehicle_slot
from sb3_quadq.envs.rewards import RAMP_MERGE_WEIGHTS, ramp_merge_reward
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
        *(
            (f"{slot}_{name}", scale, f"{slot.replace('_', ' ')} vehicle: {doc}")
            for slot in _SLOTS
            for name, scale, doc in VEHICLE_FEATURES
        ),
    )
    CONTROL_ERROR_CHANNELS = ("position_error [10 m]", "speed_error [m/s]")
    JERK_AXIS = "longitudinal"
    TASK_SCHEMA: ClassVar[dict] = {
        "lanes_count": Key("int", 1, 5),
        "ego_start": Key("float", 0.0, 100.0),
        "merge_distance": Key("float", 90.0, 1000.0),
        "acceleration_lane_length": Key("float", 30.0, 500.0),
        "acceleration_range": Key("interval", -10.0, 10.0),
        "min_safe_gap": Key("float", 0.0, 50.0),
        "safe_time_gap": Key("float", 0.0, 5.0),
        "open_gap_distance": Key("float", 5.0, 200.0),
        "reward_weights": weights_key(RAMP_MERGE_WEIGHTS),
        "collision_penalty": Key("float", -1e6, 0.0),
        "merge_failed_penalty": Key("float", -1e6, 0.0),
        "timeout_penalty": Key("float", -1e6, 0.0),
    }

    @classmethod
    def default_config(cls) -> dict:
        config = super().default_config()
        config.update(
            {
                "lanes_count": 2,
                "ego_start": 30.0,  # [m] ego x on the ramp
                "merge_distance": 150.0,  # [m] from the ego start to the merge point (paper §5.1)
                "acceleration_lane_length": 100.0,  # [m]
                "acceleration_range": [-4.5, 2.5],  # [m/s²] (paper §4.2)
                "min_safe_gap": 2.0,  # [m] smallest bumper gap for merging and success
                "safe_time_gap": 0.5,  # [s] added time gap x follower speed for gap choice and the merge command
                "open_gap_distance": 40.0,  # [m] target slot distance from the only vehicle of an open-ended gap
                "reward_weights": dict(RAMP_MERGE_WEIGHTS),
                "collision_penalty": -100.0,
                "merge_failed_penalty": -100.0,
                "timeout_penalty": -50.0,
            }
        )
        return config

    def _check_task_config(self, config: dict) -> None:
        low, high = config["acceleration_range"]
        if not low < 0.0 < high:
            raise ValueError(
                f"Invalid config value for 'acceleration_range': {[low, high]}; allowed: [low, high] with low < 0 < high"
            )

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
        ego = MergingVehicle(self.road, ramp.position(self.config["ego_start"], 0.0), 0.0, speed)
        self.road.vehicles.insert(0, ego)
        self.road.invalidate()
        self.vehicle = ego
        self.start_lateral_y = float(ramp.position(0.0, 0.0)[1])
        self.merge_commanded = False
        self.merged = False
        self.success = False
        self.gap: tuple = (None, None)
        self.gap_reselections = 0
        self._select_gap()
        self.gap_reselections = 0
        self._start_episode()

    # ------------------------------------------------------------------------------------------ gap selection
    def _main_lane_vehicles(self) -> list:
        _, vehicles = self.road.vehicles_on_line(self.main_lane)
        return [v for v in vehicles if v is not self.vehicle]

    def _required_gap(self, follower_speed: float) -> float:
        return self.config["min_safe_gap"] + self.config["safe_time_gap"] * follower_speed

    def _select_gap(self) -> None:
        """Pick the gap closest to the ego's arrival point (see the module docstring)."""
        ego, vehicles = self.vehicle, self._main_lane_vehicles()
        aim_x = self.merge_x + self.config["acceleration_lane_length"] / 3
        mean_speed = float(np.mean([v.speed for v in vehicles])) if vehicles else ego.speed
        arrival = max(aim_x - ego.position[0], 0.0) / max(0.5 * (ego.speed + mean_speed), 5.0)
        candidates = list(zip([None, *vehicles], [*vehicles, None], strict=True))  # (lag, lead) pairs, rear to front
        best, best_cost = (None, None), np.inf
        for lag, lead in candidates:
            lead_x = lead.position[0] + lead.speed * arrival if lead else np.inf
            lag_x = lag.position[0] + lag.speed * arrival if lag else -np.inf
            if lead and lag and lead_x - lag_x - ego.LENGTH < ego.LENGTH + 2 * self._required_gap(mean_speed):
                continue
            centre = self._slot_x(lead_x if lead else None, lag_x if lag else None, aim_x)
            if abs(centre - aim_x) < best_cost:
                best, best_cost = (lead, lag), abs(centre - aim_x)
        self.gap = best
        self.gap_reselections += 1

    def _slot_x(self, lead_x: float | None, lag_x: float | None, default: float) -> float:
        if lead_x is not None and lag_x is not None:
            return 0.5 * (lead_x + lag_x)
        if lead_x is not None:
            return lead_x - self.config["open_gap_distance"]
        if lag_x is not None:
            return lag_x + self.config["open_gap_distance"]
        return default

    def _gap_feasible(self) -> bool:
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
        if lag is not None and lag.position[0] > self.lane_end_x:
            return False
        if lead is not None and lag is not None:
            length = lead.position[0] - lag.position[0] - self.vehicle.LENGTH
            return length >= self.vehicle.LENGTH + 2 * self._required_gap(lag.speed)
        return True

    def _in_gap_safely(self, time_gap: bool = True) -> bool:
        ego = self.vehicle
        lead, lag = self.gap if not self.merged else self.road.neighbour_vehicles(ego, ego.lane_index)
        needed_front = self._required_gap(ego.speed) if time_gap else self.config["min_safe_gap"]
        if lead is not None and lead.position[0] - ego.position[0] - ego.LENGTH < needed_front:
            return False
        needed_rear = self._required_gap(lag.speed) if (time_gap and lag is not None) else self.config["min_safe_gap"]
        return not (lag is not None and ego.position[0] - lag.position[0] - ego.LENGTH < needed_rear)

    # ----------------------------------------------------------------------------------------------- task
    def _update_task(self) -> None:
        ego = self.vehicle
        on_acceleration_lane = tuple(ego.lane_index) == self.acceleration_lane
        if not self.merge_commanded:
            if not self._gap_feasible():
                self._select_gap()
            if on_acceleration_lane:
                self.road.ego_intent = (ego, self.main_lane)  # lagging drivers see the ego alongside
                if self._in_gap_safely():
                    self.merge_commanded = True
                    ego.target_lane_index = self.main_lane
        on_main = self.road.line_of.get(tuple(ego.lane_index)) == self.road.line_of[self.main_lane]
        if self.merge_commanded and on_main and not self.merged:
            _, lateral = ego.lane.local_coordinates(ego.position)
            if abs(lateral) <= 0.5:
                self.merged = True
                self.road.ego_intent = None
        self.success = self.merged and not ego.crashed and self._in_gap_safely(time_gap=False)
        if self.success:
            self.metrics.completion_time = self.time

    def _slot(self) -> tuple[float, float, float]:
        """Target slot position [m], speed [m/s] and acceleration [m/s²] along the main road."""
        lead, lag = self.gap
        present = [v for v in (lead, lag) if v is not None]
        ego = self.vehicle
        x = self._slot_x(lead.position[0] if lead else None, lag.position[0] if lag else None, ego.position[0])
        if not present:
            return x, ego.speed, ego.action["acceleration"]
        speed = float(np.mean([v.speed for v in present]))
        acc = float(np.mean([v.action["acceleration"] for v in present]))
        return x, speed, acc

    def control_error(self) -> tuple[np.ndarray, np.ndarray]:
        """Δs = [position error to the target slot (10 m), speed error (m/s)] and its rate; positive = accelerate."""
        ego = self.vehicle
        x, speed, acc = self._slot()
        ego_vx = ego.speed * np.cos(ego.heading)
        error = np.array([(x - ego.position[0]) / POSITION_SCALE, speed - ego.speed])
        rate = np.array([(speed - ego_vx) / POSITION_SCALE, acc - ego.action["acceleration"]])
        return error, rate

    def gap_distances(self) -> list[float]:
        """Δd_lng [m]: longitudinal distances from the ego to the target gap's existing lead and lag."""
        return [v.position[0] - self.vehicle.position[0] for v in self.gap if v is not None]

    def _reward_terms(self) -> dict[str, float]:
        return self.table1_reward(self.gap_distances(), self.action_type.last_action, self.dt, self.config["reward_weights"])

    @staticmethod
    def table1_reward(gap_distances: list[float], acceleration: float, dt: float, weights: dict) -> dict:
        """Table 1 ramp-merge reward terms from the state (see :func:`sb3_quadq.envs.rewards.ramp_merge_reward`)."""
        return ramp_merge_reward(gap_distances, acceleration, dt, weights)

    def _termination(self) -> tuple[bool, bool, str]:
        ego = self.vehicle
        if ego.crashed:
            return True, False, "collision"
        if self.success:
            return True, False, "success"
        if tuple(ego.lane_index) == self.acceleration_lane and ego.position[0] + ego.LENGTH / 2 >= self.lane_end_x:
            return True, False, "merge_failed"
        if ego.position[0] >= self.lane_end_x + EXIT_LENGTH - ego.LENGTH:
            return True, False, "merge_failed"
        if self.time >= self.config["duration"] - 1e-9:
            return False, True, "timeout"
        return False, False, ""

    def _command(self) -> float:
        return float(self.merge_commanded)

    # -------------------------------------------------------------------------------------------- observation
    def observation_vector(self) -> np.ndarray:
        ego = self.vehicle
        _, lateral = self.road.network.get_lane(ego.target_lane_index).local_coordinates(ego.position)
        on_main = self.road.line_of.get(tuple(ego.lane_index)) == self.road.line_of[self.main_lane]
        values = [
            ego.speed,
            self._last["long_acc"],
            -lateral,
            -ego.heading,
            self.merge_x - ego.position[0],
            self.lane_end_x - ego.position[0],
            float(self.merge_commanded),
            float(on_main),
        ]
        features = [v / scale for v, (_, scale, _) in zip(values, self.FEATURES, strict=False)]
        lead, lag = self.gap
        own_front, _ = self.road.neighbour_vehicles(ego, ego.lane_index)
        lead_front = self.road.neighbour_vehicles(lead, self.main_lane)[0] if lead is not None else None
        lag_rear = self.road.neighbour_vehicles(lag, self.main_lane)[1] if lag is not None else None
        for other, absent in ((lead, 100.0), (lag, -100.0), (own_front, 100.0), (lead_front, 100.0), (lag_rear, -100.0)):
            features += vehicle_slot(ego, other, absent)
        return np.array(features)

    def _record_gaps(self) -> None:
        ego = self.vehicle
        front, rear = self.road.neighbour_vehicles(ego, ego.lane_index)
        lead, lag = self.gap
        pairs = [(front, ego), (ego, rear)]
        if tuple(ego.lane_index) == self.acceleration_lane or self.merge_commanded:
            pairs += [(lead, ego), (ego, lag)]
        for a, b in pairs:
            if a is not None and b is not None and a.position[0] - b.position[0] >= (a.LENGTH + b.LENGTH) / 2:
                self._record_pair_gap(a, b)
