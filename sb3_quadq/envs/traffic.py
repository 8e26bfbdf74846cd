"""Surrounding traffic of the paper (§5.1): departures, driver profiles, IDM/MOBIL vehicles that may yield.

Every vehicle gets its own initial speed in [30, 50] km/h, departure interval in [5, 10] s per lane and
desired speed in [80, 120] km/h; it follows IDM and changes lanes with MOBIL. A configurable share of
drivers is aggressive (high acceleration, short gaps, rarely yields) or defensive (the opposite). Lagging
vehicles see the ego's announced lane change or merge (``FastRoad.ego_intent``) and either yield (treat
the ego as their leader, with bounded braking) or do not (close up or overtake through MOBIL).

Profiles are applied as instance attributes, so no class attribute of highway-env is ever modified.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from highway_env.road.road import LaneIndex
from highway_env.vehicle.behavior import IDMVehicle
from highway_env.vehicle.kinematics import Vehicle

from sb3_quadq.envs.controllers import ScalarIDMMixin
from sb3_quadq.envs.road import FastLaneMixin, FastRoad

KMH = 1 / 3.6


@dataclass(frozen=True)
class DriverProfile:
    """IDM / MOBIL parameters of one kind of driver.

    :param name: profile name
    :param acc_max: IDM maximum acceleration a_max [m/s²]
    :param comfort_decel: IDM comfortable deceleration b [m/s²] (positive)
    :param jam_distance: IDM minimum bumper gap s0 [m]
    :param time_headway: IDM desired time headway T [s]
    :param politeness: MOBIL politeness in [0, 1]
    :param lane_change_gain: MOBIL minimum acceleration gain to change lane [m/s²]
    :param max_braking_imposed: MOBIL safe braking limit imposed on the new follower [m/s²]
    :param yield_probability: probability that this driver yields to a merging / lane-changing ego
    :param yield_max_decel: strongest braking accepted when yielding [m/s²]
    """

    name: str
    acc_max: float
    comfort_decel: float
    jam_distance: float
    time_headway: float
    politeness: float
    lane_change_gain: float
    max_braking_imposed: float
    yield_probability: float
    yield_max_decel: float


#: Normal drivers use the paper's IDM values (s0 = 1 m, T = 1 s, a_max = 2 m/s², b = 1.5 m/s²).
NORMAL = DriverProfile("normal", 2.0, 1.5, 1.0, 1.0, 0.3, 0.2, 2.0, 0.5, 2.5)
AGGRESSIVE = DriverProfile("aggressive", 3.5, 3.0, 0.5, 0.6, 0.0, 0.1, 3.0, 0.1, 1.5)
DEFENSIVE = DriverProfile("defensive", 1.2, 1.0, 2.5, 1.6, 0.6, 0.4, 1.0, 0.9, 3.0)
PROFILES = {p.name: p for p in (NORMAL, AGGRESSIVE, DEFENSIVE)}


class TrafficVehicle(FastLaneMixin, ScalarIDMMixin, IDMVehicle):
    """An IDM/MOBIL vehicle with its own driver profile that may yield to the ego.

    :param road: the road
    :param position: initial position [m]
    :param heading: initial heading [rad]
    :param speed: initial speed [m/s]
    :param target_speed: desired speed v0 [m/s]
    :param profile: driver profile
    :param will_yield: whether this driver yields to the ego's announced move
    """

    MIN_SPEED = 0.0

    def __init__(
        self,
        road: FastRoad,
        position: np.ndarray,
        heading: float = 0.0,
        speed: float = 0.0,
        target_speed: float | None = None,
        profile: DriverProfile = NORMAL,
        will_yield: bool = False,
    ) -> None:
        super().__init__(road, position, heading, speed, target_speed=target_speed)
        self.profile = profile
        self.will_yield = will_yield
        # Instance attributes shadow IDMVehicle's class constants for this vehicle only.
        self.COMFORT_ACC_MAX = profile.acc_max
        self.COMFORT_ACC_MIN = -profile.comfort_decel
        self.DISTANCE_WANTED = profile.jam_distance + self.LENGTH  # highway-env measures centre to centre
        self.TIME_WANTED = profile.time_headway
        self.POLITENESS = profile.politeness
        self.LANE_CHANGE_MIN_ACC_GAIN = profile.lane_change_gain
        self.LANE_CHANGE_MAX_BRAKING_IMPOSED = profile.max_braking_imposed

    def act(self, action: dict | str | None = None) -> None:
        """IDM + MOBIL, then yielding to the ego if it announced a move into this vehicle's lane ahead of it."""
        if self.crashed:
            return
        self.idm_mobil_act()
        if self.will_yield and self.road.ego_intent is not None:
            ego, target_lane = self.road.ego_intent
            same_line = self.road.lane_group(target_lane) == self.road.lane_group(self.lane_index)
            if same_line and self.lane_distance_to(ego) > 0:
                front, _ = self.road.neighbour_vehicles(self, self.lane_index)
                if front is None or self.lane_distance_to(front) > self.lane_distance_to(ego):
                    yield_acc = max(self.acceleration(self, ego), -self.profile.yield_max_decel)
                    self.action["acceleration"] = min(self.action["acceleration"], yield_acc)

    def step(self, dt: float) -> None:
        # Never drive backwards (Vehicle.MIN_SPEED is only a soft limit).
        self.action["acceleration"] = max(self.action["acceleration"], -self.speed / dt)
        super().step(dt)


@dataclass
class Departure:
    """One vehicle's entry into the road (what the paper randomises per vehicle)."""

    lane: int
    time: float
    initial_speed: float
    desired_speed: float
    profile: str


@dataclass
class TrafficSpawner:
    """Departures at the upstream end of each entry lane; removal at the downstream end.

    Departures before the episode start are placed analytically (free-road IDM travel for the vehicle's
    age, kept behind its leader at a safe gap), so no warm-up simulation is needed.

    :param entry_lanes: lane index at the upstream end of each traffic lane (lane id = position in the list)
    :param exit_x: vehicles whose coordinate along the road (``progress``) passes this are removed [m]
    :param departure_interval: [min, max] departure interval per lane [s]
    :param initial_speed: [min, max] initial speed [m/s]
    :param desired_speed: [min, max] desired speed [m/s]
    :param shares: share of ``"aggressive"`` and ``"defensive"`` drivers (the rest are normal)
    :param entry_clearance: a departure waits until the last vehicle is this far from the entry [m]
    :param progress: a vehicle's coordinate along the road for the exit test (default: its world x; a curved road
        passes its arc length)
    """

    entry_lanes: list[LaneIndex]
    exit_x: float
    departure_interval: tuple[float, float]
    initial_speed: tuple[float, float]
    desired_speed: tuple[float, float]
    shares: dict[str, float]
    entry_clearance: float = 15.0
    progress: Callable[[np.ndarray], float] | None = None
    log: list[Departure] = field(default_factory=list)
    next_departure: list[float] = field(default_factory=list)

    def _draw(self, rng: np.random.Generator, lane: int, time: float) -> tuple[Departure, DriverProfile, bool]:
        p_agg, p_def = self.shares["aggressive"], self.shares["defensive"]
        name = str(rng.choice(["normal", "aggressive", "defensive"], p=[1.0 - p_agg - p_def, p_agg, p_def]))
        profile = PROFILES[name]
        departure = Departure(
            lane=lane,
            time=time,
            initial_speed=float(rng.uniform(*self.initial_speed)),
            desired_speed=float(rng.uniform(*self.desired_speed)),
            profile=name,
        )
        will_yield = bool(rng.random() < profile.yield_probability)
        return departure, profile, will_yield

    def populate(self, road: FastRoad, rng: np.random.Generator, reserved: dict[int, list[float]] | None = None) -> None:
        """Place the vehicles that departed before t = 0 and schedule the next departures.

        :param road: the road to fill
        :param rng: the env's random generator
        :param reserved: per lane, coordinates already taken (e.g. by the ego) that traffic keeps clear of
        """
        reserved = reserved or {}
        self.log, self.next_departure = [], []
        for lane_id, lane_index in enumerate(self.entry_lanes):
            # Departure times before t = 0, most recent first, and the first one after t = 0.
            phase = float(rng.uniform(*self.departure_interval))
            self.next_departure.append(float(rng.uniform(0.0, phase)))
            time = self.next_departure[-1] - phase
            placed: list[tuple[float, float]] = []
            candidates = []
            while True:
                departure, profile, will_yield = self._draw(rng, lane_id, time)
                x, v = _free_travel(departure, profile, -time)
                if x > self.exit_x:
                    break
                candidates.append((departure, profile, will_yield, x, v))
                time -= float(rng.uniform(*self.departure_interval))
            # Oldest (furthest downstream) first, so each vehicle can be kept behind its leader.
            for departure, profile, will_yield, x, v in reversed(candidates):
                for x_lead, v_lead in placed[-1:]:
                    gap = profile.jam_distance + Vehicle.LENGTH + profile.time_headway * v
                    if x > x_lead - gap:
                        x, v = x_lead - gap, min(v, v_lead)
                if x < 0 or any(abs(x - r) < self.entry_clearance for r in reserved.get(lane_id, [])):
                    continue
                self._add(road, lane_index, x, v, departure, profile, will_yield)
                placed.append((x, v))
            self.log.extend(sorted((c[0] for c in candidates), key=lambda d: d.time))
        road.invalidate()

    def _add(self, road, lane_index, x, speed, departure, profile, will_yield) -> None:
        position, heading = road.position_along(lane_index, x)  # continues along a lane chain (a curve) if any
        vehicle = TrafficVehicle(
            road,
            position,
            heading=heading,
            speed=speed,
            target_speed=departure.desired_speed,
            profile=profile,
            will_yield=will_yield,
        )
        road.vehicles.append(vehicle)

    def step(self, road: FastRoad, rng: np.random.Generator, time: float) -> None:
        """Spawn due departures (when the entry is clear) and remove vehicles past the exit.

        :param road: the road
        :param rng: the env's random generator
        :param time: current simulation time [s]
        """
        changed = False
        for lane_id, lane_index in enumerate(self.entry_lanes):
            if time < self.next_departure[lane_id]:
                continue
            lane = road.network.get_lane(lane_index)
            s_sorted, _ = road.vehicles_on_line(lane_index)
            start = road.line_coordinate(lane_index, lane.position(0.0, 0.0))
            if s_sorted and s_sorted[0] - start < self.entry_clearance:
                continue  # entry blocked: the departure waits
            departure, profile, will_yield = self._draw(rng, lane_id, time)
            self._add(road, lane_index, 0.0, departure.initial_speed, departure, profile, will_yield)
            self.log.append(departure)
            self.next_departure[lane_id] = time + float(rng.uniform(*self.departure_interval))
            changed = True
        progress = self.progress or (lambda position: position[0])
        kept = [v for v in road.vehicles if not (isinstance(v, TrafficVehicle) and progress(v.position) > self.exit_x)]
        if len(kept) != len(road.vehicles):
            road.vehicles[:] = kept
            changed = True
        if changed:
            road.invalidate()


def _free_travel(departure: Departure, profile: DriverProfile, age: float, dt: float = 0.25) -> tuple[float, float]:
    """Distance and speed after ``age`` seconds of free-road IDM driving from the departure speed."""
    x, v = 0.0, departure.initial_speed
    for _ in range(int(age / dt)):
        a = profile.acc_max * (1.0 - (v / departure.desired_speed) ** 4)
        a = max(a, -v / dt)  # a desired speed far below the initial one brakes to it, never to driving backwards
        x += v * dt + 0.5 * a * dt * dt
        v += a * dt
    return x, v
