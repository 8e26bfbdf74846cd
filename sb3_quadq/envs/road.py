"""A highway-env ``Road`` that answers neighbour, lane and collision queries fast.

highway-env's ``Road.neighbour_vehicles`` scans every vehicle for every query (O(n²) per frame),
``get_closest_lane_index`` scans every lane for every vehicle, and ``Road.step`` checks every pair of
vehicles for collisions. :class:`FastRoad` subclasses ``Road`` and keeps the semantics while caching:

- straight lanes that lie on one line (segments ``a→b→c`` of the same lane) are grouped into one
  *lane line*; once per frame the vehicles on each line are sorted by their coordinate along it, so a
  neighbour query is a binary search, and it sees across segment boundaries (highway-env issue #626);
- lanes that continue each other end to start and include a circular arc (a curved segment between straight
  ones, ``CircularLane``) form one *lane chain* with a coordinate along it (arc length), cached and searched the same
  way, so that traffic on and near the curve sees its leaders across the straight/curve boundaries, and gaps along
  the chain are measured along its lanes (:meth:`FastRoad.chain_distance`);
- a vehicle keeps its current lane while it is within that lane, and only then are all lanes scanned;
- collision pairs are pre-selected with one vectorised distance test before highway-env's exact check.
"""

from __future__ import annotations

from bisect import bisect_left
from dataclasses import dataclass, field

import numpy as np
from highway_env.road.lane import AbstractLane, CircularLane, StraightLane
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


@dataclass
class LaneChain:
    """Lanes (straight or circular) that continue each other end to start, seen as one lane with an arc-length coordinate.

    A position belongs to the first lane whose end it has not passed (before the first lane: the first lane, after
    the last: the last), and its coordinate is its longitudinal coordinate on that lane plus the lane's offset.

    :param indices: the lane indices, upstream first
    :param lanes: the lanes
    """

    indices: list[LaneIndex]
    lanes: list[AbstractLane]
    offsets: list[float] = field(default_factory=list)
    half_width: float = AbstractLane.DEFAULT_WIDTH / 2

    def __post_init__(self) -> None:
        self.offsets = list(np.cumsum([0.0] + [lane.length for lane in self.lanes[:-1]]))
        self.half_width = max(lane.width / 2 for lane in self.lanes)

    @property
    def length(self) -> float:
        return float(self.offsets[-1] + self.lanes[-1].length)

    def segment(self, position: np.ndarray) -> tuple[int, float, float]:
        """The lane of the chain that ``position`` belongs to, with the local coordinates on it.

        :return: lane number in the chain, longitudinal coordinate on that lane [m], lateral coordinate [m]
        """
        last = len(self.lanes) - 1
        for k, lane in enumerate(self.lanes):
            s, lat = lane.local_coordinates(position)
            if s < lane.length or k == last:
                return k, float(s), float(lat)
        raise AssertionError("unreachable")

    def coordinate(self, position: np.ndarray) -> tuple[float, float]:
        """Coordinate along the chain [m] and lateral offset from its centre line (right positive) [m]."""
        k, s, lat = self.segment(position)
        return s + self.offsets[k], lat

    def coordinates(self, positions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`coordinate` of many positions (shape (n, 2)) at once."""
        s_all = np.empty(len(positions))
        lat_all = np.empty(len(positions))
        todo = np.ones(len(positions), dtype=bool)
        last = len(self.lanes) - 1
        for k, lane in enumerate(self.lanes):
            s, lat = _local_coordinates(lane, positions)
            take = todo & (s < lane.length) if k < last else todo
            s_all[take] = s[take] + self.offsets[k]
            lat_all[take] = lat[take]
            todo &= ~take
        return s_all, lat_all


def _local_coordinates(lane: AbstractLane, positions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``lane.local_coordinates`` of many positions: straight and circular lanes, as highway-env computes them."""
    if type(lane) is StraightLane:
        delta = positions - lane.start
        return delta @ lane.direction, delta @ lane.direction_lateral
    if isinstance(lane, CircularLane):
        delta = positions - lane.center
        phi = np.arctan2(delta[:, 1], delta[:, 0])
        phi = lane.start_phase + ((phi - lane.start_phase + np.pi) % (2 * np.pi) - np.pi)  # highway-env's wrap_to_pi
        r = np.linalg.norm(delta, axis=1)
        return lane.direction * (phi - lane.start_phase) * lane.radius, lane.direction * (lane.radius - r)
    coordinates = np.array([lane.local_coordinates(p) for p in positions]).reshape(-1, 2)
    return coordinates[:, 0], coordinates[:, 1]


class FastRoad(Road):
    """A :class:`highway_env.road.road.Road` with a per-frame sorted vehicle cache per lane line.

    Neighbour queries on the lanes of a lane chain (a road with a circular curve) use the chain's cache. Those on
    other lanes that are not straight (e.g. the converging part of an on-ramp) scan the vehicles as highway-env
    does, on that lane and the lanes that continue it geometrically (:meth:`connected_lanes`).

    :param network: the road network
    :param np_random: the env's random generator (the only source of randomness)
    :param record_history: record vehicle histories for display
    """

    def __init__(self, network: RoadNetwork, np_random: np.random.Generator, record_history: bool = False) -> None:
        super().__init__(network=network, np_random=np_random, record_history=record_history)
        self.lines: list[LaneLine] = []
        self.line_of: dict[LaneIndex, int] = {}
        self.chains: list[LaneChain] = []
        self.chain_of: dict[LaneIndex, int] = {}
        self._chain_of_lane: dict[int, int] = {}  # id(lane) -> chain, for lane_distance_to(other, lane)
        self._group_chains()
        self._group_lanes()
        self.frame = 0
        self._cache_frame = -1
        self._cache: list[tuple[list[float], list[RoadObject]]] = []
        self._chain_cache: list[tuple[list[float], list[RoadObject]]] = []
        self._chain_s: dict[tuple[int, int], float] = {}  # (chain, id(object)) -> coordinate, this frame
        # Set by the env while the ego announces a move into a lane: (ego, target lane index). Traffic reads it to yield.
        self.ego_intent: tuple[Vehicle, LaneIndex] | None = None
        self._connected: dict[LaneIndex, list[tuple[AbstractLane, float]]] = {}

    def _group_chains(self) -> None:
        """Lane chains: maximal sequences of lanes continuing each other end to start that contain a circular arc."""
        lanes = self.network.lanes_dict()
        if not any(isinstance(lane, CircularLane) for lane in lanes.values()):
            return
        successor: dict[LaneIndex, LaneIndex] = {}
        predecessor: dict[LaneIndex, LaneIndex] = {}
        for index, lane in lanes.items():
            end, heading = lane.position(lane.length, 0.0), lane.heading_at(lane.length)
            for other_index, other in lanes.items():
                if other_index == index or other_index in predecessor:
                    continue
                turn = (other.heading_at(0.0) - heading + np.pi) % (2 * np.pi) - np.pi
                if np.linalg.norm(other.position(0.0, 0.0) - end) < CONNECTION_TOLERANCE and abs(turn) < 1e-3:
                    successor[index], predecessor[other_index] = other_index, index
                    break
        for index, lane in lanes.items():
            if not isinstance(lane, CircularLane) or index in self.chain_of:
                continue
            first, seen = index, {index}
            while first in predecessor and predecessor[first] not in seen:  # upstream to the chain's first lane
                first = predecessor[first]
                seen.add(first)
            sequence = [first]
            while sequence[-1] in successor and successor[sequence[-1]] not in sequence:
                sequence.append(successor[sequence[-1]])
            chain = LaneChain(sequence, [lanes[i] for i in sequence])
            for i in sequence:
                self.chain_of[i] = len(self.chains)
                self._chain_of_lane[id(lanes[i])] = len(self.chains)
            self.chains.append(chain)

    def _group_lanes(self) -> None:
        for index, lane in self.network.lanes_dict().items():
            if type(lane) is not StraightLane:  # SineLane subclasses StraightLane but is not straight
                continue
            if index in self.chain_of:  # continues into (or out of) a curve: searched along its chain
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
        self._chain_s = {}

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
        self._chain_cache = []
        self._chain_s = {}
        for chain_id, chain in enumerate(self.chains):
            if not objects:
                self._chain_cache.append(([], []))
                continue
            s, lat = chain.coordinates(positions)
            for o, s_o in zip(objects, s, strict=True):
                self._chain_s[(chain_id, id(o))] = float(s_o)
            on = (np.abs(lat) <= chain.half_width + ON_LANE_MARGIN) & (s >= -5.0) & (s < chain.length + 5.0)
            idx = np.nonzero(on)[0]
            order = idx[np.argsort(s[idx], kind="stable")]
            self._chain_cache.append(([float(s[i]) for i in order], [objects[i] for i in order]))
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
            chain_id = self.chain_of.get(tuple(lane_index))
            if chain_id is None:
                return self._neighbours_on_curved_lane(vehicle, tuple(lane_index))
            s_sorted, objects = self._chain_vehicles(chain_id)
            return self._search(s_sorted, objects, vehicle, self.chain_coordinate(chain_id, vehicle))
        if self._cache_frame != self.frame:
            self._build_cache()
        s_sorted, objects = self._cache[line_id]
        return self._search(s_sorted, objects, vehicle, self.lines[line_id].coordinate(vehicle.position))

    @staticmethod
    def _search(
        s_sorted: list[float], objects: list[RoadObject], vehicle: Vehicle, s: float
    ) -> tuple[RoadObject | None, RoadObject | None]:
        """The first object at or ahead of ``s`` and the last one behind it, other than ``vehicle``."""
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
        """Vehicles on the lane line (or lane chain) of ``lane_index``, sorted by their coordinate along it.

        :param lane_index: a straight lane, or a lane of a chain
        :return: coordinates [m] and vehicles
        """
        lane_index = tuple(lane_index)
        if lane_index not in self.line_of and lane_index in self.chain_of:
            return self._chain_vehicles(self.chain_of[lane_index])
        if self._cache_frame != self.frame:
            self._build_cache()
        return self._cache[self.line_of[lane_index]]

    def line_coordinate(self, lane_index: LaneIndex, position: np.ndarray) -> float:
        """Coordinate of ``position`` along the lane line (or lane chain) of ``lane_index`` [m]."""
        lane_index = tuple(lane_index)
        if lane_index not in self.line_of and lane_index in self.chain_of:
            return self.chains[self.chain_of[lane_index]].coordinate(position)[0]
        return self.lines[self.line_of[lane_index]].coordinate(position)

    def lane_group(self, lane_index: LaneIndex) -> tuple[str, int] | None:
        """What a neighbour search on ``lane_index`` runs along: ``("line", i)``, ``("chain", i)`` or ``None``."""
        lane_index = tuple(lane_index)
        if lane_index in self.line_of:
            return "line", self.line_of[lane_index]
        if lane_index in self.chain_of:
            return "chain", self.chain_of[lane_index]
        return None

    def _chain_vehicles(self, chain_id: int) -> tuple[list[float], list[RoadObject]]:
        if self._cache_frame != self.frame:
            self._build_cache()
        return self._chain_cache[chain_id]

    def chain_coordinate(self, chain_id: int, obj: RoadObject) -> float:
        """Coordinate of ``obj`` along lane chain ``chain_id`` [m] (computed once per frame)."""
        if self._cache_frame != self.frame:
            self._build_cache()
        key = (chain_id, id(obj))
        if key not in self._chain_s:
            self._chain_s[key] = self.chains[chain_id].coordinate(obj.position)[0]
        return self._chain_s[key]

    def chain_distance(self, lane: AbstractLane, rear: RoadObject, front: RoadObject) -> float | None:
        """Distance from ``rear`` to ``front`` along the chain of ``lane`` [m], ``None`` when ``lane`` is in none.

        highway-env measures it on one lane (``lane.local_coordinates``), which across a straight/curve boundary
        mixes a projection on the straight line with an arc length.
        """
        chain_id = self._chain_of_lane.get(id(lane))
        if chain_id is None:
            return None
        return self.chain_coordinate(chain_id, front) - self.chain_coordinate(chain_id, rear)

    def position_along(self, lane_index: LaneIndex, longitudinal: float) -> tuple[np.ndarray, float]:
        """World position and heading at ``longitudinal`` [m] along ``lane_index``, continued along its chain if any.

        :param lane_index: a lane (for a lane of a chain, ``longitudinal`` is the chain coordinate)
        :param longitudinal: coordinate along the lane [m]
        :return: position [m] and heading [rad] on the lane centre
        """
        chain_id = self.chain_of.get(tuple(lane_index))
        if chain_id is None:
            lane = self.network.get_lane(lane_index)
            return lane.position(longitudinal, 0.0), lane.heading_at(longitudinal)
        chain = self.chains[chain_id]
        k = len(chain.lanes) - 1
        while k > 0 and longitudinal < chain.offsets[k]:
            k -= 1
        lane, s = chain.lanes[k], longitudinal - chain.offsets[k]
        return lane.position(s, 0.0), lane.heading_at(s)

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
    """Vehicle mixin: update the lane through :meth:`FastRoad.closest_lane_index` (current lane first), and measure
    distances along lane chains (:meth:`FastRoad.chain_distance`) where the lane belongs to one."""

    def lane_distance_to(self, other: RoadObject, lane: AbstractLane = None) -> float:
        road = self.road
        if other and isinstance(road, FastRoad) and road.chains:
            distance = road.chain_distance(lane or self.lane, self, other)
            if distance is not None:
                return distance
        return super().lane_distance_to(other, lane)

    def on_state_update(self) -> None:
        if self.road:
            if isinstance(self.road, FastRoad):
                self.lane_index = self.road.closest_lane_index(self.position, self.heading, self.lane_index)
            else:
                self.lane_index = self.road.network.get_closest_lane_index(self.position, self.heading)
            self.lane = self.road.network.get_lane(self.lane_index)
            if self.road.record_history:
                self.history.appendleft(self.create_from(self))
