"""``LaneChange-v0``: the paper's lane-change task (§4.1, §5.1), learned lateral control.

Road: a straight one-way segment, ``road_length`` = 350 m, ``lanes_count`` = 3 lanes of 4 m. Optionally the segment
has one circular curve between two straight parts (highway-env ``CircularLane``s, concentric, so the lanes stay 4 m
apart): ``curve_radius`` [m] (``None`` or 0, the default: straight; else at least 100 m) is the radius of the
start-lane centre line, ``curve_direction`` (``"left"``, the default, or ``"right"``) the way it turns,
``curve_start`` [m] (default 100) where it begins and ``curve_length`` [m] (default 200) its arc length, both
measured along the start lane (the arc may turn by at most 90°, and at least 10 m of straight road follow it). All
longitudinal distances (``road_length``, ``ego_start``, ``command_distance``, ...) are then measured along the
start-lane centre, the lateral position from it (radially on the curve), and the heading relative to the lane;
``info["ego_x"]`` and ``info["ego_lateral"]`` are those road coordinates. The ``curvature`` feature is the curvature
of the ego's lane; the ego's yaw rate on the curve, v/R, is part of the Table 1 yaw-rate penalty and of the yaw-rate
and lateral-acceleration metrics.

Ego and decision module: the ego starts in the middle lane near the upstream end; after ``command_distance`` =
150 m the decision module commands a change to the left or the right lane, choosing at random among the feasible
sides (``command_direction`` can force one). A side is feasible (MOBIL's safety criterion) when the bumper gaps to its
leader and lagger are at least ``command_min_gap`` and neither the ego behind the new leader nor the new lagger
behind the ego would have to brake harder than ``command_safe_decel`` (each with its own IDM); while no side is, the
command waits, but only until the ego is ``command_latest_distance`` = 120 m from the end of the segment; after that
the decision module issues no command and the ego keeps its lane. Before the command (and without one) the target
lane is the start lane (lane keeping).

Action: yaw acceleration a_lt [rad/s²], ``Box(-max_yaw_acceleration, max_yaw_acceleration)`` (default ±1.0),
integrated to a yaw rate bounded by ``max_yaw_rate`` (default 0.5 rad/s). A positive value turns the ego to the
right (highway-env's heading convention: y grows to the right). Longitudinal: the paper's adapted IDM.

Control error (eq. 6), positive = a positive yaw acceleration is needed:
``[lateral offset to the target-lane centre, measured to the right [m], lateral speed error v·sin(road heading −
ego heading) [m/s]]`` (``control_error_heading = "lateral_speed"``, the default; ``"angle"``, the first version,
has the heading error [rad] as the second channel).

Episode end: ``"success"`` once the ego has stayed within ``success_lateral_tolerance`` of the target-lane centre
and ``success_heading_tolerance`` of the road heading for ``settle_time`` (terminated), or, in an episode where the
decision module issued no command, when the ego reaches the end of the segment so settled in its lane (the lane
keeping it was asked for); ``"collision"``; ``"offroad"`` when the ego centre leaves the carriageway; ``"timeout"``
when the ego reaches the end of the segment unsettled (terminated) or after ``duration`` seconds (truncated).
Terminal penalties: ``collision_penalty`` = ``offroad_penalty`` = -20, ``timeout_penalty`` = -10.

Why the decision module stops commanding 120 m before the end, why the heading channel is a lateral speed, and what
the discount does to this task (γ = 0.95 against 0.99): docs/environments.md, "Lane change".
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np
from highway_env.road.lane import CircularLane, LineType, StraightLane
from highway_env.road.road import RoadNetwork

from sb3_quadq.envs.base import DrivingTaskEnv
from sb3_quadq.envs.config import Key, weights_key
from sb3_quadq.envs.mirror import Mirror, named_mirror, signs_negating
from sb3_quadq.envs.observation import VEHICLE_FEATURES, vehicle_slot
from sb3_quadq.envs.rewards import LANE_CHANGE_WEIGHTS, lane_change_reward
from sb3_quadq.envs.road import FastRoad, LaneChain
from sb3_quadq.envs.traffic import KMH
from sb3_quadq.envs.vehicles import YawAccelerationAction

LANE_WIDTH = 4.0
SPEED_LIMIT = 40.0  # [m/s]: above the 120 km/h desired speeds (lanes clip target speeds to their limit)
# [m] smallest curve radius: at 33 m/s (120 km/h) the curve alone then takes 0.33 of the 0.5 rad/s yaw-rate bound
MIN_CURVE_RADIUS = 100.0
#: ``command`` (``info["command"]``, ``checkpoint_metrics.csv``) of each side: left is towards lane 0.
COMMAND_SIDES = {"left": 1, "right": -1}

_SLOTS = ("current_front", "current_rear", "left_front", "left_rear", "right_front", "right_rear")


class LaneChangeEnv(DrivingTaskEnv):
    """Lane change on a three-lane highway, the RL action being the yaw acceleration.

    :param config: config overrides (see ``default_config`` and the module docstring)
    :param render_mode: ``None``, ``"human"`` or ``"rgb_array"``
    """

    #: ``"observation"`` entries: (name, scale, meaning); the value is quantity / scale. Lateral quantities
    #: are positive to the LEFT here (as ``info["ego_lateral"]``).
    FEATURES = (
        ("speed", 30.0, "ego speed [m/s]"),
        ("long_acc", 2.0, "ego longitudinal acceleration over the last step [m/s²]"),
        ("lateral", LANE_WIDTH, "ego lateral position from the start-lane centre, left positive [m]"),
        ("heading", 0.2, "ego heading relative to the road, left positive [rad]"),
        ("yaw_rate", 0.5, "ego yaw rate, left positive [rad/s]"),
        ("yaw_acceleration", 1.0, "last applied yaw acceleration, left positive [rad/s²]"),
        ("command", 1.0, "lane-change command: +1 left, -1 right, 0 not yet"),
        ("target_offset", LANE_WIDTH, "target-lane centre minus ego lateral position, left positive [m]"),
        ("to_command", 150.0, "distance left to the command point, 0 after it [m]"),
        ("to_road_end", 200.0, "distance left to the end of the segment [m]"),
        ("curvature", 0.01, "curvature of the ego's lane, left positive [1/m] (0 on straight parts)"),
        ("left_lane", 1.0, "1 if there is a lane left of the ego's lane"),
        ("right_lane", 1.0, "1 if there is a lane right of the ego's lane"),
        *(
            (f"{slot}_{name}", scale, f"{slot.replace('_', ' ')} vehicle: {doc}")
            for slot in _SLOTS
            for name, scale, doc in VEHICLE_FEATURES
        ),
    )
    TASK = "lane_change"
    CONTROL_ERROR_CHANNELS = ("lateral_offset_right [m]", "lateral_speed_error [m/s] (or heading_error [rad])")
    #: What the left/right mirror (:meth:`mirror_map`) negates: features by name, control-error channels and action
    #: entries by index; features named with left and right swap.
    MIRROR_NEGATED_FEATURES = frozenset(
        ("lateral", "heading", "yaw_rate", "yaw_acceleration", "command", "target_offset", "curvature",
         *(f"{slot}_dy" for slot in _SLOTS))
    )  # fmt: skip
    MIRROR_NEGATED_CHANNELS = (0, 1)
    MIRROR_NEGATED_ACTIONS = (0,)  # the yaw acceleration
    JERK_AXIS = "lateral"
    _chain: LaneChain | None = None  # the start lane's lane chain on a curved road (its coordinate is the road's)
    TASK_SCHEMA: ClassVar[dict] = {
        "lanes_count": Key("int", 3, 7, default=3),
        "road_length": Key("float", 200.0, 2000.0, default=350.0),  # [m] (paper §5.1)
        "ego_start": Key("float", 0.0, 100.0, default=5.0),  # [m] from the upstream end
        "command_distance": Key("float", 10.0, 1000.0, default=150.0),  # [m] travelled before the command (paper §5.1)
        "command_direction": Key("choice", choices=("random", "left", "right"), default="random"),
        # [m] decision module: smallest bumper gap to the target lane's cars
        "command_min_gap": Key("float", 0.0, 100.0, default=2.0),
        # [m/s²] decision module (MOBIL safety): braking it may impose
        "command_safe_decel": Key("float", 0.1, 10.0, default=2.0),
        # [m] before the segment end: no command after that (lane keeping)
        "command_latest_distance": Key("float", 0.0, 1000.0, default=120.0),
        "max_yaw_acceleration": Key("float", 0.01, 10.0, default=1.0),  # [rad/s²] action bound
        "max_yaw_rate": Key("float", 0.01, 2.0, default=0.5),  # [rad/s]
        # heading channel of the control error (docs/environments.md, "Control error")
        "control_error_heading": Key("choice", choices=("lateral_speed", "angle"), default="lateral_speed"),
        "curve_radius": Key("float_or_none", 0.0, 1e5, default=None),  # [m] start-lane centre; None or 0: straight road
        "curve_direction": Key("choice", choices=("left", "right"), default="left"),
        "curve_start": Key("float", 10.0, 2000.0, default=100.0),  # [m] along the start lane
        "curve_length": Key("float", 1.0, 2000.0, default=200.0),  # [m] arc length along the start lane
        "success_lateral_tolerance": Key("float", 0.01, 2.0, default=0.25),  # [m]
        "success_heading_tolerance": Key("float", 0.001, 0.5, default=0.03),  # [rad]
        "settle_time": Key("float", 0.0, 10.0, default=1.0),  # [s]
        "reward_weights": weights_key(LANE_CHANGE_WEIGHTS),
        "collision_penalty": Key("float", -1e6, 0.0, default=-20.0),
        "offroad_penalty": Key("float", -1e6, 0.0, default=-20.0),
        "timeout_penalty": Key("float", -1e6, 0.0, default=-10.0),
    }

    def _check_task_config(self, config: dict) -> None:
        if config["ego_start"] + config["command_distance"] > config["road_length"] - 50.0:
            raise ValueError(
                "Invalid config: 'ego_start' + 'command_distance' must leave at least 50 m of 'road_length', got "
                f"{config['ego_start']} + {config['command_distance']} and {config['road_length']}"
            )
        if config["ego_start"] + config["command_distance"] > config["road_length"] - config["command_latest_distance"]:
            raise ValueError(
                "Invalid config: 'ego_start' + 'command_distance' must leave at least 'command_latest_distance' of "
                f"'road_length', got {config['ego_start']} + {config['command_distance']}, "
                f"{config['command_latest_distance']} and {config['road_length']}"
            )
        radius = config["curve_radius"]
        if not radius:
            return
        if radius < MIN_CURVE_RADIUS:
            raise ValueError(
                f"Invalid config value for 'curve_radius': {radius!r}; allowed: None or 0 (straight road) or a number "
                f"in [{MIN_CURVE_RADIUS}, 100000.0]"
            )
        if config["curve_start"] < config["ego_start"]:
            raise ValueError(
                "Invalid config: 'curve_start' must not be before 'ego_start' (the ego starts on the straight part), got "
                f"{config['curve_start']} and {config['ego_start']}"
            )
        if config["curve_start"] + config["curve_length"] > config["road_length"] - 10.0:
            raise ValueError(
                "Invalid config: 'curve_start' + 'curve_length' must leave at least 10 m of straight road before "
                f"'road_length', got {config['curve_start']} + {config['curve_length']} and {config['road_length']}"
            )
        if config["curve_length"] / radius > np.pi / 2 + 1e-9:
            raise ValueError(
                "Invalid config: 'curve_length' / 'curve_radius' (the angle the curve turns) must be at most pi/2, got "
                f"{config['curve_length']} / {radius}"
            )

    def mirror_map(self) -> Mirror:
        """The left/right mirror of this task's observation and action (``sb3_quadq.envs.mirror``).

        The task is its own mirror image (a change to the left mirrored is one to the right, under the mirrored
        actions, with the same rewards) on a straight road with the ego starting in the middle lane.
        """
        if self.config["curve_radius"] or self.config["lanes_count"] % 2 == 0:
            raise ValueError(
                "The lane change is its own mirror image only on a straight road with the start lane in the middle: "
                "'curve_radius' must be None or 0 and 'lanes_count' odd, got "
                f"{self.config['curve_radius']!r} and {self.config['lanes_count']!r}"
            )
        sources, signs = named_mirror([name for name, _, _ in self.FEATURES], self.MIRROR_NEGATED_FEATURES)
        channels = len(self.CONTROL_ERROR_CHANNELS)
        channel_signs = signs_negating(channels, self.MIRROR_NEGATED_CHANNELS)
        return Mirror(
            sources={"observation": sources, "control_error": np.arange(channels), "control_error_rate": np.arange(channels)},
            signs={"observation": signs, "control_error": channel_signs, "control_error_rate": channel_signs},
            action_signs=signs_negating(self.action_space.shape[0], self.MIRROR_NEGATED_ACTIONS),
        )

    def _make_action_type(self) -> YawAccelerationAction:
        return YawAccelerationAction(self, self.config["max_yaw_acceleration"], self.config["max_yaw_rate"])

    # ---------------------------------------------------------------------------------------------- scene
    @property
    def start_lane(self) -> int:
        return self.config["lanes_count"] // 2

    def lane_center_y(self, lane_id: int) -> float:
        """World y of the centre line of lane ``lane_id`` [m] (lane 0 is the leftmost)."""
        return lane_id * LANE_WIDTH

    def _network(self) -> RoadNetwork:
        """The straight segment a→b, or with a curve: straight a→b, circular b→c, straight c→d."""
        n, length = self.config["lanes_count"], self.config["road_length"]
        if not self.config["curve_radius"]:
            return RoadNetwork.straight_road_network(
                n, start=0.0, length=length, speed_limit=SPEED_LIMIT, nodes_str=("a", "b")
            )
        radius, start, arc = self.config["curve_radius"], self.config["curve_start"], self.config["curve_length"]
        right = self.config["curve_direction"] == "right"  # highway-env: y grows to the right, so does the heading
        sign = 1.0 if right else -1.0
        angle = arc / radius
        y_ref = self.lane_center_y(self.start_lane)
        center = np.array([start, y_ref + sign * radius])
        phase = -sign * np.pi / 2  # the point of the circle straight across from the centre at the curve start
        exit_direction = np.array([np.cos(sign * angle), np.sin(sign * angle)])
        network = RoadNetwork()
        for i in range(n):
            y = self.lane_center_y(i)
            lines = [
                LineType.CONTINUOUS_LINE if i == 0 else LineType.STRIPED,
                LineType.CONTINUOUS_LINE if i == n - 1 else LineType.NONE,
            ]  # as highway-env's straight_road_network
            network.add_lane("a", "b", StraightLane([0.0, y], [start, y], line_types=lines, speed_limit=SPEED_LIMIT))
            lane_radius = radius - sign * (y - y_ref)  # concentric: lanes on the inside have the smaller radius
            # A CONTINUOUS_LINE is drawn as one straight segment from the lane's start to its end: draw the arc's edges
            # as CONTINUOUS (a curve of short segments).
            curve_lines = [LineType.CONTINUOUS if t == LineType.CONTINUOUS_LINE else t for t in lines]
            curve = CircularLane(center, lane_radius, phase, phase + sign * angle, clockwise=right, line_types=curve_lines,
                                 speed_limit=SPEED_LIMIT)  # fmt: skip
            network.add_lane("b", "c", curve)
            end = curve.position(curve.length, 0.0)
            exit_end = end + (length - start - arc) * exit_direction
            network.add_lane("c", "d", StraightLane(end, exit_end, line_types=lines, speed_limit=SPEED_LIMIT))
        return network

    def _reset(self) -> None:
        n, length = self.config["lanes_count"], self.config["road_length"]
        network = self._network()
        self.road = FastRoad(network, self.np_random, record_history=self.config["show_trajectories"])
        self._chain = self.road.chains[self.road.chain_of[("a", "b", self.start_lane)]] if self.road.chains else None
        self._segments = {}
        progress = None
        if self._chain is not None:
            # Exit test on the last straight, one projection (monotonic along the road for curves up to 90°).
            exit_lane, offset = self._chain.lanes[-1], self._chain.offsets[-1]
            (x0, y0), (dx, dy) = (float(v) for v in exit_lane.start), (float(v) for v in exit_lane.direction)
            progress = lambda position: offset + (position[0] - x0) * dx + (position[1] - y0) * dy  # noqa: E731
        self.spawner = self._make_spawner([("a", "b", i) for i in range(n)], exit_x=length, progress=progress)
        x0 = self.config["ego_start"]
        self.spawner.populate(self.road, self.np_random, reserved={self.start_lane: [x0]})
        lane = network.get_lane(("a", "b", self.start_lane))
        speed = float(self.np_random.uniform(*self.config["initial_speed_kmh"])) * KMH
        desired = float(self.np_random.uniform(*self.config["desired_speed_kmh"])) * KMH
        ego = self.action_type.vehicle_class(self.road, lane.position(x0, 0.0), 0.0, speed, desired,
                                             self.config["max_yaw_rate"])  # fmt: skip
        self.road.vehicles.insert(0, ego)
        self.road.invalidate()
        self.vehicle = ego
        self.start_lateral_y = self.lane_center_y(self.start_lane)
        self.command = 0
        self.target_lane = self.start_lane
        self.command_x = x0 + self.config["command_distance"]
        self.command_time = np.nan
        self.settle_start = np.nan
        self.settled = False
        self._start_episode()

    # ----------------------------------------------------------------------------------------------- task
    def _side_feasible(self, lane_id: int) -> bool:
        """Decision module: is the change into ``lane_id`` safe now (bumper gaps to its leader and lagger)?"""
        if not 0 <= lane_id < self.config["lanes_count"]:
            return False
        ego = self.vehicle
        front, rear = self.road.neighbour_vehicles(ego, ("a", "b", lane_id))
        min_gap, safe_decel = self.config["command_min_gap"], self.config["command_safe_decel"]
        x_ego = self._road_position(ego)[0]
        front_unsafe = False
        if front is not None:
            distance = self._road_position(front)[0] - x_ego
            front_unsafe = distance - ego.LENGTH < min_gap or ego.idm_acceleration_behind(front, distance) < -safe_decel
        rear_unsafe = rear is not None and (
            x_ego - self._road_position(rear)[0] - ego.LENGTH < min_gap or rear.acceleration(rear, ego) < -safe_decel
        )
        return not (front_unsafe or rear_unsafe)

    def _issue_command(self) -> None:
        wanted = ["left", "right"] if self.config["command_direction"] == "random" else [self.config["command_direction"]]
        feasible = [s for s in wanted if self._side_feasible(self.start_lane - COMMAND_SIDES[s])]
        if not feasible:
            return
        side = feasible[int(self.np_random.integers(len(feasible)))] if len(feasible) > 1 else feasible[0]
        self.command = COMMAND_SIDES[side]
        self.target_lane = self.start_lane - self.command  # left = towards lane 0
        self.command_time = self.time
        target_index = ("a", "b", self.target_lane)
        self.vehicle.target_lane_index = target_index
        self.road.ego_intent = (self.vehicle, target_index)

    def _update_task(self) -> None:
        ego = self.vehicle
        x, y = self._road_position(ego)
        latest_x = self.config["road_length"] - self.config["command_latest_distance"]
        if self.command == 0 and self.command_x <= x <= latest_x:
            self._issue_command()
        if self.command != 0 and self.road.ego_intent is not None and ego.lane_index[2] == self.target_lane:
            self.road.ego_intent = None  # in the lane: the followers' own IDM takes over
        inside = (
            abs(self.lane_center_y(self.target_lane) - y) <= self.config["success_lateral_tolerance"]
            and abs(self.heading_error()) <= self.config["success_heading_tolerance"]
            and self._settled_longitudinally()
        )
        if not inside:
            self.settle_start = np.nan
            return
        if np.isnan(self.settle_start):
            self.settle_start = self.time
        if self.command != 0 and self.time - self.settle_start >= self.config["settle_time"] - 1e-9:
            self.settled = True
            self.metrics.completion_time = self.settle_start - self.command_time

    def _settled_longitudinally(self) -> bool:
        """The longitudinal part of "settled" (none here: the IDM drives; ``LaneChangeJoint-v0`` has one)."""
        return True

    # ----------------------------------------------------------------------------------------- road frame
    def _segment(self, vehicle) -> tuple[int, float, float]:
        """The start lane's chain segment at ``vehicle`` and its local coordinates there (curved road; once a frame)."""
        x, y = float(vehicle.position[0]), float(vehicle.position[1])
        cached = self._segments.get(id(vehicle))
        if cached is None or cached[0] != (x, y):
            cached = ((x, y), self._chain.segment(vehicle.position))
            self._segments[id(vehicle)] = cached
        return cached[1]

    def _road_position(self, vehicle) -> tuple[float, float]:
        """(distance along the start-lane centre, lateral position, right positive, with lane 0 at 0) [m].

        On the straight road these are the world x and y; on the curved one the arc length along the start lane and
        the radial offset from it, as if the road were straightened.
        """
        if self._chain is None:
            return vehicle.position[0], vehicle.position[1]
        k, s, lat = self._segment(vehicle)
        return s + self._chain.offsets[k], self.start_lateral_y + lat

    def _relative_heading(self) -> tuple[float, float]:
        """Ego heading relative to the road [rad] (right positive) and the road's curvature at the ego [1/m] (right
        positive: the rate at which the road heading turns per metre travelled there)."""
        ego = self.vehicle
        if self._chain is None:
            return ego.heading, 0.0
        k, s, lat = self._segment(ego)
        lane = self._chain.lanes[k]
        relative = ego.heading - lane.heading_at(s)
        relative = float(np.arctan2(np.sin(relative), np.cos(relative)))
        if not isinstance(lane, CircularLane):
            return relative, 0.0
        # Radius through the ego's position, not the lane's: ψ_road turns by ds/r as the ego moves by ds.
        return relative, lane.direction / (lane.radius - lat * lane.direction)

    def lane_curvature(self) -> float:
        """Curvature of the ego's lane [1/m], left positive (0 on straight lanes)."""
        lane = self.vehicle.lane
        return -lane.direction / lane.radius if isinstance(lane, CircularLane) else 0.0

    def heading_error(self) -> float:
        """Road heading minus ego heading [rad], wrapped to (-π, π] (the road heading is 0 on straight parts)."""
        heading = self._relative_heading()[0]
        return -float(np.arctan2(np.sin(heading), np.cos(heading)))

    def control_error(self) -> tuple[np.ndarray, np.ndarray]:
        """Δs = [lateral offset to the target-lane centre (rightward, m), heading channel] and its rate.

        The heading channel is the lateral speed error v·sin(heading error) [m/s] (``control_error_heading =
        "lateral_speed"``) or the heading error itself [rad] (``"angle"``). Positive entries call for a positive
        (rightward) yaw acceleration.
        """
        ego = self.vehicle
        lateral_error = self.lane_center_y(self.target_lane) - self._road_position(ego)[1]
        heading_error = self.heading_error()
        relative_heading, curvature = self._relative_heading()
        beta = np.arctan(0.5 * np.tan(ego.action["steering"]))
        lateral_rate = -ego.speed * np.sin(relative_heading + beta)  # Frenet: ḋ = v sin(ψ - ψ_road + β)
        heading_rate = -ego.yaw_rate
        if curvature:
            heading_rate += ego.speed * np.cos(relative_heading + beta) * curvature  # the road turns under the ego
        if self.config["control_error_heading"] == "lateral_speed":
            # d/dt [v sin h] = v' sin h + v cos h h', with h' = -ω and v' the acceleration over the last step.
            speed = ego.speed
            heading_rate = self._last["long_acc"] * np.sin(heading_error) + speed * np.cos(heading_error) * heading_rate
            heading_error = speed * np.sin(heading_error)
        return np.array([lateral_error, heading_error]), np.array([lateral_rate, heading_rate])

    def _reward_terms(self) -> dict[str, float]:
        ego = self.vehicle
        return lane_change_reward(
            lateral_deviation=self._road_position(ego)[1] - self.lane_center_y(self.target_lane),
            yaw_acceleration=self.action_type.last_yaw_acceleration,
            yaw_rate=ego.yaw_rate,
            dt=self.dt,
            weights=self.config["reward_weights"],
        )

    def _termination(self) -> tuple[bool, bool, str]:
        ego = self.vehicle
        x, y = self._road_position(ego)
        half_road = LANE_WIDTH / 2
        if ego.crashed:
            return True, False, "collision"
        if not -half_road <= y <= self.lane_center_y(self.config["lanes_count"] - 1) + half_road:
            return True, False, "offroad"
        if self.settled:
            return True, False, "success"
        if x + ego.LENGTH / 2 >= self.config["road_length"]:
            if self.command == 0 and self.time - self.settle_start >= self.config["settle_time"] - 1e-9:
                return True, False, "success"  # no command could be issued in time: the lane was kept
            return True, False, "timeout"
        if self.time >= self.config["duration"] - 1e-9:
            return False, True, "timeout"
        return False, False, ""

    def _command(self) -> float:
        return float(self.command)

    def _was_commanded(self) -> bool:
        return self.command != 0  # the command, once issued, is never withdrawn

    # -------------------------------------------------------------------------------------------- observation
    def observation_vector(self) -> np.ndarray:
        ego, n = self.vehicle, self.config["lanes_count"]
        lane_id = ego.lane_index[2]
        x, y = self._road_position(ego)
        lateral = -(y - self.start_lateral_y)
        values = [
            ego.speed,
            self._last["long_acc"],
            lateral,
            -self._relative_heading()[0],
            -ego.yaw_rate,
            -self.action_type.last_yaw_acceleration,
            self.command,
            -(self.lane_center_y(self.target_lane) - y),
            max(self.command_x - x, 0.0) if self.command == 0 else 0.0,
            self.config["road_length"] - x,
            self.lane_curvature(),
            float(lane_id > 0),
            float(lane_id < n - 1),
        ]
        features = [v / scale for v, (_, scale, _) in zip(values, self.FEATURES, strict=False)]
        frame = self._road_position if self._chain is not None else None
        for side in (lane_id, lane_id - 1, lane_id + 1):
            if 0 <= side < n:
                front, rear = self.road.neighbour_vehicles(ego, ("a", "b", side))
            else:
                front = rear = None
            features += vehicle_slot(ego, front, 100.0, frame) + vehicle_slot(ego, rear, -100.0, frame)
        return np.array(features)

    def _record_gaps(self) -> None:
        ego = self.vehicle
        lanes = {ego.lane_index[2], self.target_lane}
        for lane_id in lanes:
            front, rear = self.road.neighbour_vehicles(ego, ("a", "b", lane_id))
            for a, b in ((front, ego), (ego, rear)):
                if a is None or b is None:
                    continue
                if self._road_position(a)[0] - self._road_position(b)[0] >= (a.LENGTH + b.LENGTH) / 2:
                    self._record_pair_gap(a, b)
