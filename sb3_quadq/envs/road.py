"""A highway-env ``Road`` that answers neighbour, lane and collision queries fast.

highway-env's ``Road.neighbour_vehicles`` scans every vehicle for every query (O(n²) per frame),
``get_closest_lane_index`` scans every lane for every vehicle, and ``Road.step`` checks every pair of
vehicles for collisions. :class:`FastRoad` subclasses ``Road`` and keeps the semantics while caching:

- straight lanes that lie on one line (segments ``a→b→c`` of the same lane) are grouped into one
  *lane line*; once per frame the vehicles on each line are sorted by their coordinate along it, so a
  neighbour query is a binary search, and it sees across segment boundaries (highway-env issue #626);
- a vehicle keeps its current lane while it is within that lane, and only then are all lanes scanned;
- collision pairs are pre-selected with one vectorised distance test before highway-env's exact check.
"""

from __future__ import annotations

from bisect import bisect_left
from dataclasses import dataclass, field

import numpy as np
from highway_env.road.lane import AbstractLane, StraightLane
from highway_env.road.road import LaneIndex, Road, RoadNetwork
from highway_env.vehicle.kinematics import Vehicle
from highway_env.vehicle.objects import Landmark, RoadObject

# highway-env counts a vehicle on a lane when its centre is within half a lane width plus this margin.
ON_LANE_MARGIN = 1.0
# [m] a lane continues another when its start is this close to the other's end
CONNECTION_TOLERANCE = 0.1


@dataclass
class LaneLine:
    """Straight lanes that lie on one line, seen as one lane for neighbour queries.

    :param origin: a point of the line [m]
    :param direction: unit vector along the line
    :param lanes: the lanes on the line
    """

    origin: np.ndarray
    direction: np.ndarray
    lanes: list[AbstractLane] = field(default_factory=list)
    half_width: float = AbstractLane.DEFAULT_WIDTH / 2
    s_min: float = np.inf
    s_max: float = -np.inf

    @property
    def lateral_direction(self) -> np.ndarray:
        return np.array([-self.direction[1], self.direction[0]])

    def add(self, lane: StraightLane) -> None:
        self.lanes.append(lane)
        s_start = float(np.dot(lane.start - self.origin, self.direction))
        self.s_min = min(self.s_min, s_start)
        self.s_max = max(self.s_max, s_start + lane.length)
        self.half_width = max(self.half_width, lane.width / 2)

    def coordinate(self, position: np.ndarray) -> float:
        return float(np.dot(position - self.origin, self.direction))


class FastRoad(Road):
    """A :class:`highway_env.road.road.Road` with a per-frame sorted vehicle cache per lane line.

    Neighbour queries on lanes that are not straight (e.g. the converging part of an on-ramp) scan the vehicles
    as highway-env does, on that lane and the lanes that continue it geometrically (:meth:`connected_lanes`).

    :param network: the road network
    :param np_random: the env's random generator (the only source of randomness)
    :param record_history: record vehicle histories for display
    """

    def __init__(self, network: RoadNetwork, np_random: np.random.Generator, record_history: bool = False) -> None:
        super().__init__(network=network, np_random=np_random, record_history=record_history)
        self.lines: list[LaneLine] = []
        self.line_of: dict[LaneIndex, int] = {}
        self._group_lanes()
        self.frame = 0
        self._cache_frame = -1
        self._cache: list[tuple[list[float], list[RoadObject]]] = []
        # Set by the env while the ego announces a move into a lane: (ego, target lane index). Traffic reads it to yield.
        self.ego_intent: tuple[Vehicle, LaneIndex] | None = None
        self._connected: dict[LaneIndex, list[tuple[AbstractLane, float]]] = {}

    def _group_lanes(self) -> None:
        for index, lane in self.network.lanes_dict().items():
            if type(lane) is not StraightLane:  # SineLane subclasses StraightLane but is not straight
                continue
            for line_id, line in enumerate(self.lines):
                offset = lane.start - line.origin
                collinear = abs(np.dot(lane.direction, line.direction) - 1) < 1e-9
                if collinear and abs(np.dot(offset, line.lateral_direction)) < 1e-6:
                    line.add(lane)
                    self.line_of[index] = line_id
                    break
            else:
                line = LaneLine(origin=lane.start.astype(float), direction=lane.direction.astype(float))
                line.add(lane)
                self.line_of[index] = len(self.lines)
                self.lines.append(line)

    def invalidate(self) -> None:
        """Drop the neighbour cache (call after adding or removing vehicles)."""
        self._cache_frame = -1

    def _build_cache(self) -> None:
        objects = [o for o in self.vehicles + self.objects if not isinstance(o, Landmark)]
        self._cache = []
        if objects:
            positions = np.array([o.position for o in objects])
        for line in self.lines:
            if not objects:
                self._cache.append(([], []))
                continue
            rel = positions - line.origin
            s = rel @ line.direction
            lat = rel @ line.lateral_direction
            on = (np.abs(lat) <= line.half_width + ON_LANE_MARGIN) & (s >= line.s_min - 5.0) & (s < line.s_max + 5.0)
            idx = np.nonzero(on)[0]
            order = idx[np.argsort(s[idx], kind="stable")]
            self._cache.append(([float(s[i]) for i in order], [objects[i] for i in order]))
        self._cache_frame = self.frame

    def neighbour_vehicles(
        self, vehicle: Vehicle, lane_index: LaneIndex = None
    ) -> tuple[RoadObject | None, RoadObject | None]:
        """Preceding and following vehicle of ``vehicle`` on ``lane_index`` (default: its own lane).

        Same contract as :meth:`highway_env.road.road.Road.neighbour_vehicles`, answered from the cache.

        :param vehicle: the vehicle whose neighbours are wanted
        :param lane_index: the lane to look on; the vehicle is projected on it
        :return: preceding vehicle, following vehicle (``None`` where there is none)
        """
        lane_index = lane_index or vehicle.lane_index
        if not lane_index:
            return None, None
        line_id = self.line_of.get(tuple(lane_index))
        if line_id is None:
            return self._neighbours_on_curved_lane(vehicle, tuple(lane_index))
        if self._cache_frame != self.frame:
            self._build_cache()
        s_sorted, objects = self._cache[line_id]
        s = self.lines[line_id].coordinate(vehicle.position)
        i = bisect_left(s_sorted, s)
        front = rear = None
        j = i
        while j < len(objects):
            if objects[j] is not vehicle:
                front = objects[j]
                break
            j += 1
        j = i - 1
        while j >= 0:
            if objects[j] is not vehicle and s_sorted[j] < s:
                rear = objects[j]
                break
            j -= 1
        return front, rear

    def connected_lanes(self, lane_index: LaneIndex) -> list[tuple[AbstractLane, float]]:
        """The lane and the lanes that continue it end to start, with their offsets along it [m].

        highway-env's connected-lane search pairs lanes by id (lane 0 of the next edge), so from an on-ramp that
        converges into the rightmost lane it continues on the leftmost one; here a lane continues another only
        where its start is the other's end.

        :param lane_index: a lane
        :return: ``(lane, offset)`` pairs, the lane itself first
        """
        if lane_index not in self._connected:
            lane = self.network.get_lane(lane_index)
            start, end = lane.position(0.0, 0.0), lane.position(lane.length, 0.0)
            found = [(lane, 0.0)]
            for index, other in self.network.lanes_dict().items():
                if index == lane_index:
                    continue
                if np.linalg.norm(other.position(0.0, 0.0) - end) < CONNECTION_TOLERANCE:
                    found.append((other, lane.length))
                elif np.linalg.norm(other.position(other.length, 0.0) - start) < CONNECTION_TOLERANCE:
                    found.append((other, -other.length))
            self._connected[lane_index] = found
        return self._connected[lane_index]

    def _neighbours_on_curved_lane(
        self, vehicle: Vehicle, lane_index: LaneIndex
    ) -> tuple[RoadObject | None, RoadObject | None]:
        """highway-env's search (projection on the lane and the lanes connected to it) with geometric connections."""
        lanes = self.connected_lanes(lane_index)
        s = lanes[0][0].local_coordinates(vehicle.position)[0]
        front = rear = None
        s_front, s_rear = np.inf, -np.inf
        for other in self.vehicles + self.objects:
            if other is vehicle or isinstance(other, Landmark):
                continue
            for lane, offset in lanes:
                s_other, lat = lane.local_coordinates(other.position)
                if not lane.on_lane(other.position, s_other, lat, margin=ON_LANE_MARGIN):
                    continue
                s_other += offset
                if s <= s_other < s_front:
                    s_front, front = s_other, other
                if s_rear < s_other < s:
                    s_rear, rear = s_other, other
                break
        return front, rear

    def vehicles_on_line(self, lane_index: LaneIndex) -> tuple[list[float], list[RoadObject]]:
        """Vehicles on the lane line of ``lane_index``, sorted by their coordinate along it.

        :param lane_index: a straight lane
        :return: coordinates [m] and vehicles
        """
        if self._cache_frame != self.frame:
            self._build_cache()
        return self._cache[self.line_of[tuple(lane_index)]]

    def line_coordinate(self, lane_index: LaneIndex, position: np.ndarray) -> float:
        """Coordinate of ``position`` along the lane line of ``lane_index`` [m]."""
        return self.lines[self.line_of[tuple(lane_index)]].coordinate(position)

    def closest_lane_index(self, position: np.ndarray, heading: float, current: LaneIndex | None) -> LaneIndex:
        """The lane a vehicle is on: its current lane while it is inside it, else the closest lane.

        :param position: the vehicle position [m]
        :param heading: the vehicle heading [rad]
        :param current: the lane index the vehicle had
        :return: a lane index
        """
        if current is not None:
            lane = self.network.get_lane(current)
            s, lat = lane.local_coordinates(position)
            if abs(lat) <= lane.width_at(s) / 2 and 0.0 <= s <= lane.length:
                return current
        return self.network.get_closest_lane_index(position, heading)

    def step(self, dt: float) -> None:
        """Step every vehicle, then resolve collisions among pre-selected close pairs.

        :param dt: timestep [s]
        """
        for vehicle in self.vehicles:
            vehicle.step(dt)
        self.frame += 1
        n = len(self.vehicles)
        if n > 1:
            positions = np.array([v.position for v in self.vehicles])
            radius = np.array([v.diagonal / 2 for v in self.vehicles])
            reach = np.array([abs(v.speed) * dt for v in self.vehicles])
            dist = np.linalg.norm(positions[:, None, :] - positions[None, :, :], axis=-1)
            close = dist <= radius[:, None] + radius[None, :] + reach[:, None] + reach[None, :]
            for i, j in zip(*np.nonzero(np.triu(close, 1)), strict=True):
                self.vehicles[i].handle_collisions(self.vehicles[j], dt)
        for vehicle in self.vehicles:
            for other in self.objects:
                vehicle.handle_collisions(other, dt)


class FastLaneMixin:
    """Vehicle mixin: update the lane through :meth:`FastRoad.closest_lane_index` (current lane first)."""

    def on_state_update(self) -> None:
        if self.road:
            if isinstance(self.road, FastRoad):
                self.lane_index = self.road.closest_lane_index(self.position, self.heading, self.lane_index)
            else:
                self.lane_index = self.road.network.get_closest_lane_index(self.position, self.heading)
            self.lane = self.road.network.get_lane(self.lane_index)
            if self.road.record_history:
                self.history.appendleft(self.create_from(self))
