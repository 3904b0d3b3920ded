"""Fast road network and roads: same results as highway-env's, fewer Python loops.

- ``FastRoadNetwork.get_closest_lane_index``: one vectorized distance over all lanes (cached
  lane geometry) instead of one Python call per lane; ``np.argmin`` over the same values in the
  same order, so the same lane wins, ties included.
- ``FastRoad.neighbour_vehicles`` / ``close_objects_to``: lane coordinates of all vehicles at
  once; the front/rear/closest choices reproduce upstream's loop order and tie-breaking.
- ``FastRoad.step``: the collision sphere pre-check over all pairs at once; only pairs that
  pass it go to upstream's exact ``handle_collisions``, in upstream's order.
- ``FastRegulatedRoad``: each vehicle's constant-speed prediction is computed once per
  regulation round instead of once per pair of vehicles (upstream's prediction is a pure
  function of the vehicle's state; a prediction that could depend on a target speed is
  recomputed after any conflict resolution).
"""

from __future__ import annotations

import bisect
from typing import Any

import numpy as np
from highway_env import utils
from highway_env.road.regulation import RegulatedRoad
from highway_env.road.road import LaneIndex, Road, RoadNetwork
from highway_env.vehicle.controller import ControlledVehicle
from highway_env.vehicle.objects import Landmark

from telldrive.driving.fast import geometry
from telldrive.driving.fast import vehicles as fast_vehicles
from telldrive.driving.fast.geometry import LaneTable

_ROUTE_PREDICTION = ControlledVehicle.predict_trajectory_constant_speed


class FastRoadNetwork(RoadNetwork):
    _table: LaneTable | None = None
    _indexes: list[LaneIndex] | None = None

    def add_lane(self, _from: str, _to: str, lane: Any) -> None:
        super().add_lane(_from, _to, lane)
        self.invalidate()

    def invalidate(self) -> None:
        """Drop the lane geometry cache (done by ``add_lane``; call it after other edits)."""
        self._table = None
        self._indexes = None

    def _lane_table(self) -> tuple[LaneTable, list[LaneIndex]]:
        if self._table is None or self._indexes is None:
            indexes: list[LaneIndex] = []
            lanes = []
            for _from, to_dict in self.graph.items():
                for _to, lane_list in to_dict.items():
                    for _id, lane in enumerate(lane_list):
                        indexes.append((_from, _to, _id))
                        lanes.append(lane)
            self._table = LaneTable(lanes)
            self._indexes = indexes
        return self._table, self._indexes

    def get_closest_lane_index(
        self, position: np.ndarray, heading: float | None = None
    ) -> LaneIndex:
        table, indexes = self._lane_table()
        return indexes[int(np.argmin(table.distances(position, heading)))]

    def closest_lane_indices(self, positions: np.ndarray, headings: np.ndarray) -> list[LaneIndex]:
        """``get_closest_lane_index`` of many (position, heading) pairs at once."""
        table, indexes = self._lane_table()
        best = table.closest_many(positions, headings)
        return [indexes[i] for i in best.tolist()]


def _positions(objects: list[Any]) -> np.ndarray:
    if not objects:
        return np.empty((0, 2))
    return np.array([o.position for o in objects], dtype=np.float64)


class _ActView:
    """The road as the vehicles see it while they decide (positions do not move meanwhile).

    With the network's lane table: every object's coordinates on every lane in one pass, and
    per lane the objects on it (upstream's ``on_lane(margin=1)``) sorted stably by s.
    """

    def __init__(self, objects: list[Any], table: LaneTable | None) -> None:
        self.objects = objects
        self.points = _positions(objects)
        self.index = {id(o): i for i, o in enumerate(objects)}
        self.searchable = np.fromiter(
            (not isinstance(o, Landmark) for o in objects), dtype=bool, count=len(objects)
        )
        self.table = table if objects else None
        # lane index -> (object indices on the lane, sorted stably by s; their s values)
        self.lanes: dict[LaneIndex, tuple[list[int], list[float]]] = {}
        # id(lane) -> (lane, s, lateral) of every object (the lane is kept alive with its id)
        self._coords: dict[int, tuple[Any, np.ndarray, np.ndarray]] = {}
        if self.table is not None:
            t = self.table
            s_all, r_all = t.coordinates_many(self.points)
            on = (
                self.searchable[:, None]
                & (np.abs(r_all) <= t.on_lateral)
                & (s_all >= t.on_low)
                & (s_all < t.on_high)
            )
            order = np.argsort(np.where(on, s_all, np.inf), axis=0, kind="stable")
            self.s_all, self.r_all = s_all, r_all
            self._s_rows, self._r_rows = s_all.tolist(), r_all.tolist()
            self._on_count = on.sum(axis=0).tolist()
            self._order = order.T.tolist()
            self._sorted = np.take_along_axis(s_all, order, axis=0).T.tolist()

    def _column(self, lane: Any) -> int | None:
        return None if self.table is None else self.table.col.get(id(lane))

    def coords(self, lane: Any) -> tuple[np.ndarray, np.ndarray]:
        """``lane.local_coordinates`` of every object, computed once per lane and round."""
        col = self._column(lane)
        if col is not None:
            return self.s_all[:, col], self.r_all[:, col]
        entry = self._coords.get(id(lane))
        if entry is None:
            s_v, lat_v = geometry.local_coordinates(lane, self.points)
            entry = (lane, s_v, lat_v)
            self._coords[id(lane)] = entry
        return entry[1], entry[2]

    def local(self, lane: Any, obj: Any) -> tuple[Any, Any] | None:
        """``lane.local_coordinates(obj.position)`` from the round's arrays, if available."""
        i = self.index.get(id(obj))
        if i is None:
            return None
        if self.table is not None:
            col = self.table.col.get(id(lane))
            if col is not None:
                return self._s_rows[i][col], self._r_rows[i][col]
        if not geometry.supported(lane):
            return None
        s_v, lat_v = self.coords(lane)
        return s_v[i], lat_v[i]

    def on_lane(self, lane_index: LaneIndex, lane: Any) -> tuple[list[int], list[float]]:
        entry = self.lanes.get(lane_index)
        if entry is None:
            col = self._column(lane)
            if col is not None:
                k = self._on_count[col]
                entry = (self._order[col][:k], self._sorted[col][:k])
            else:
                s_v, lat_v = self.coords(lane)
                on = (
                    self.searchable
                    & (np.abs(lat_v) <= lane.width_at(0) / 2 + 1)
                    & (s_v >= -lane.VEHICLE_LENGTH)
                    & (s_v < lane.length + lane.VEHICLE_LENGTH)
                )
                idx = np.flatnonzero(on)
                order = idx[np.argsort(s_v[idx], kind="stable")]
                entry = (order.tolist(), s_v[order].tolist())
            self.lanes[lane_index] = entry
        return entry


class FastRoad(Road):
    """Road with vectorized neighbour search, proximity queries and collision pre-check."""

    _act_view: _ActView | None = None

    def act(self) -> None:
        fast_vehicles.promote(self.vehicles)
        network = self.network
        table = network._lane_table()[0] if isinstance(network, FastRoadNetwork) else None
        self._act_view = _ActView(self.vehicles + self.objects, table)
        try:
            super().act()
        finally:
            self._act_view = None

    def _neighbours_from_view(
        self, view: _ActView, vehicle: Any, lane_index: LaneIndex, lane: Any, s: float
    ) -> tuple[Any, Any]:
        order, values = view.on_lane(lane_index, lane)
        me = view.index.get(id(vehicle), -1)
        objects = view.objects
        n = len(values)
        v_front = v_rear = None
        # Front: the smallest s_v >= s; of equal ones, upstream keeps the last in road order.
        k = bisect.bisect_left(values, s)
        while k < n and order[k] == me:
            k += 1
        if k < n:
            best = values[k]
            last = k
            while k + 1 < n and values[k + 1] == best:
                k += 1
                if order[k] != me:
                    last = k
            v_front = objects[order[last]]
        # Rear: the largest s_v < s; of equal ones, upstream keeps the first in road order.
        k = bisect.bisect_left(values, s) - 1
        while k >= 0 and order[k] == me:
            k -= 1
        if k >= 0:
            best = values[k]
            first = k
            while k - 1 >= 0 and values[k - 1] == best:
                k -= 1
                if order[k] != me:
                    first = k
            v_rear = objects[order[first]]
        return v_front, v_rear

    def neighbour_vehicles(
        self, vehicle: Any, lane_index: LaneIndex | None = None
    ) -> tuple[Any, Any]:
        if self.neighbour_vehicles_connected_lanes:
            return super().neighbour_vehicles(vehicle, lane_index)
        lane_index = lane_index or vehicle.lane_index
        if not lane_index:
            return None, None
        lane = self.network.get_lane(lane_index)
        if not geometry.supported(lane):
            return super().neighbour_vehicles(vehicle, lane_index)
        s = lane.local_coordinates(vehicle.position)[0]
        if self._act_view is not None:
            return self._neighbours_from_view(self._act_view, vehicle, lane_index, lane, s)
        objects = self.vehicles + self.objects
        if not objects:
            return None, None
        points = _positions(objects)
        s_v, lat_v = geometry.local_coordinates(lane, points)
        keep = np.fromiter(
            (o is not vehicle and not isinstance(o, Landmark) for o in objects),
            dtype=bool,
            count=len(objects),
        )
        on = (
            keep
            & (np.abs(lat_v) <= lane.width_at(s) / 2 + 1)
            & (s_v >= -lane.VEHICLE_LENGTH)
            & (s_v < lane.length + lane.VEHICLE_LENGTH)
        )
        v_front = v_rear = None
        front = np.flatnonzero(on & (s <= s_v))
        if len(front):
            vals = s_v[front]
            # Upstream keeps the last of equal minima (it replaces on ``s_v <= s_front``).
            v_front = objects[int(front[np.flatnonzero(vals == vals.min())[-1]])]
        rear = np.flatnonzero(on & (s_v < s))
        if len(rear):
            vals = s_v[rear]
            # ... and the first of equal maxima (it replaces on ``s_v > s_rear``).
            v_rear = objects[int(rear[int(np.argmax(vals))])]
        return v_front, v_rear

    def close_objects_to(
        self,
        vehicle: Any,
        distance: float,
        count: int | None = None,
        see_behind: bool = True,
        sort: bool = True,
        vehicles_only: bool = False,
    ) -> object:
        lane = vehicle.lane
        if lane is None or not geometry.supported(lane):
            return super().close_objects_to(
                vehicle, distance, count, see_behind, sort, vehicles_only
            )
        s0 = lane.local_coordinates(vehicle.position)[0]
        behind = -2 * vehicle.LENGTH

        def select(objects: list[Any], check_behind: bool) -> tuple[list[Any], np.ndarray]:
            if not objects:
                return [], np.empty(0)
            points = _positions(objects)
            delta = points - vehicle.position
            near = np.sqrt(np.vecdot(delta, delta)) < distance
            lane_distance = geometry.local_coordinates(lane, points)[0] - s0
            mask = near & np.fromiter(
                (o is not vehicle for o in objects), dtype=bool, count=len(objects)
            )
            if check_behind:
                mask &= behind < lane_distance
            idx = np.flatnonzero(mask)
            return [objects[int(i)] for i in idx], lane_distance[idx]

        vehicles, d_vehicles = select(self.vehicles, not see_behind)
        obstacles, d_obstacles = select(self.objects, True)
        if vehicles_only:
            objects_, dists = vehicles, d_vehicles
        else:
            objects_, dists = vehicles + obstacles, np.concatenate([d_vehicles, d_obstacles])
        if sort:
            order = np.argsort(np.abs(dists), kind="stable")
            objects_ = [objects_[int(i)] for i in order]
        if count:
            objects_ = objects_[:count]
        return objects_

    _pending_lanes: list[Any] | None = None

    def step(self, dt: float) -> None:
        # Fast vehicles defer their closest-lane update (which only they read) to one batch.
        self._pending_lanes = [] if isinstance(self.network, FastRoadNetwork) else None
        try:
            for vehicle in self.vehicles:
                vehicle.step(dt)
        finally:
            pending, self._pending_lanes = self._pending_lanes, None
        if pending:
            self._update_lanes(pending)
        vehicles, objects = self.vehicles, self.objects
        n = len(vehicles)
        if n == 0:
            return
        everything = vehicles + objects
        points = _positions(everything)
        diagonal = np.array([o.diagonal for o in everything], dtype=np.float64)
        speed = np.array([v.speed for v in vehicles], dtype=np.float64)
        delta = points[None, :, :] - points[:n, None, :]  # [i, j] = other j - self i
        dist = np.sqrt(np.vecdot(delta, delta))
        reach = (diagonal[:n, None] + diagonal[None, :]) / 2 + (speed * dt)[:, None]
        # Pairs that upstream's sphere pre-check would dismiss are no-ops: skip them, and visit
        # the others in upstream's order (by vehicle; other vehicles after it, then objects).
        candidate = ~(dist > reach)
        rows, cols = np.nonzero(np.triu(candidate[:, :n], 1))
        pairs = list(zip(rows.tolist(), cols.tolist(), strict=True))
        if objects:
            rows_o, cols_o = np.nonzero(candidate[:, n:])
            pairs += [(i, n + k) for i, k in zip(rows_o.tolist(), cols_o.tolist(), strict=True)]
            pairs.sort()
        for i, j in pairs:
            vehicles[i].handle_collisions(everything[j], dt)

    def _update_lanes(self, pending: list[Any]) -> None:
        network: Any = self.network
        positions = _positions(pending)
        headings = np.array([v.heading for v in pending], dtype=np.float64)
        for v, index in zip(
            pending, network.closest_lane_indices(positions, headings), strict=True
        ):
            v.lane_index = index
            v.lane = network.get_lane(index)


class FastRegulatedRoad(RegulatedRoad, FastRoad):
    """``RegulatedRoad`` whose conflict prediction is computed once per vehicle and round."""

    _trajectories: dict[int, tuple[np.ndarray, list[float]]] | None = None

    def enforce_road_rules(self) -> None:
        self._trajectories = {}
        try:
            super().enforce_road_rules()
        finally:
            self._trajectories = None

    def respect_priorities(self, v1: Any, v2: Any) -> Any:
        yielding = RegulatedRoad.respect_priorities(v1, v2)
        # The caller may now stop a vehicle. ControlledVehicle's prediction (along the route at
        # the current speed) does not depend on that; any other prediction may: drop it.
        if self._trajectories is not None:
            for v in (v1, v2):
                if type(v).predict_trajectory_constant_speed is not _ROUTE_PREDICTION:
                    self._trajectories.clear()
                    break
        return yielding

    def _trajectory(self, vehicle: Any, times: np.ndarray) -> tuple[np.ndarray, list[float]]:
        assert self._trajectories is not None
        key = id(vehicle)
        cached = self._trajectories.get(key)
        if cached is None:
            positions, headings = vehicle.predict_trajectory_constant_speed(times)
            cached = (np.array(positions, dtype=np.float64).reshape(-1, 2), list(headings))
            self._trajectories[key] = cached
        return cached

    def is_conflict_possible(
        self,
        v1: Any,
        v2: Any,
        horizon: int = 3,
        step: float = 0.25,
    ) -> bool:
        if self._trajectories is None or (horizon, step) != (3, 0.25):
            return bool(RegulatedRoad.is_conflict_possible(v1, v2, horizon, step))
        times = np.arange(step, horizon, step)
        positions_1, headings_1 = self._trajectory(v1, times)
        positions_2, headings_2 = self._trajectory(v2, times)
        delta = positions_2 - positions_1
        close = ~(np.sqrt(np.vecdot(delta, delta)) > v1.LENGTH)
        for t in np.flatnonzero(close):
            k = int(t)
            if utils.rotated_rectangles_intersect(
                (positions_1[k], 1.5 * v1.LENGTH, 0.9 * v1.WIDTH, headings_1[k]),
                (positions_2[k], 1.5 * v2.LENGTH, 0.9 * v2.WIDTH, headings_2[k]),
            ):
                return True
        return False


def accelerate(road: Road) -> Road:
    """Switch a stock ``Road``/``RegulatedRoad`` (and its network) to the fast classes, in place.

    In place, so that every object already holding the road (obstacles, landmarks) keeps it.
    """
    network = road.network
    if type(network) is RoadNetwork:
        network.__class__ = FastRoadNetwork
    elif not isinstance(network, FastRoadNetwork):
        raise TypeError(f"no fast variant of {type(network).__name__}")
    if type(road) is Road:
        road.__class__ = FastRoad
    elif type(road) is RegulatedRoad:
        road.__class__ = FastRegulatedRoad
    elif not isinstance(road, FastRoad):
        raise TypeError(f"no fast variant of {type(road).__name__}")
    return road
