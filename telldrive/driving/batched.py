"""A structure-of-arrays simulator: every vehicle of N envs stepped as one set of arrays.

``simulation: "batched"`` (env config; docs/simulation.md). For the same seed, config and
actions it reproduces highway-env 1.12.1 bit for bit (positions, speeds, headings, lane indices,
crashes), like ``simulation: "fast"``, but a simulation step is a fixed set of numpy calls for
all vehicles of all envs of a batch instead of Python per vehicle:

- one lane-coordinate pass (every vehicle on every lane), one front-vehicle search per lane
  query (every slot against every slot of its env), one vectorized steering controller, one IDM,
  one bicycle-model update and one closest-lane search;
- at their decision times only: MOBIL (vectorized over the vehicles whose timer fired), the
  lane-change abort rule and road following at a lane's end (scalar code, in upstream's
  vehicle order);
- the regulated road's rules (intersection) every 7 simulation steps: the predictions along
  routes and the distance test of all pairs at once, upstream's rectangle test, priorities and
  yielding on the pairs that come close;
- collisions: upstream's sphere pre-check over all pairs at once, a separating-axis filter with
  a margin, and upstream's own ``handle_collisions`` on the pairs left, in upstream's order.

What keeps it identical on any x86-64 CPU: every expression follows upstream's evaluation
order; numpy's transcendental functions take the same inner loop for a 0-d and an n-d operand
(libm for sin/cos; SVML on AVX-512 machines, libm elsewhere, for arcsin/arctan/tan/pow,
whatever the length), and ``np.power``'s fast paths for scalar exponents (x*x for 2) are taken
exactly where upstream's call takes them; dot products of 2-vectors go through the same BLAS
kernel as upstream's ``np.dot`` (``np.vecdot`` row by row, see ``fast/geometry.py``); filters
only skip pairs whose upstream test is certain to be negative.

With numba installed, the arithmetic of these passes runs in compiled kernels
(``fast/kernel.py``: the same values, the transcendental calls still numpy's, the 2-vector dot
product in the variant that equals numpy's on this CPU); without, the numpy code here.

Environments reset with the scenario's own code (the same random draws); a policy step loads
the road's objects into arrays, runs the simulation steps on the arrays and writes the state
back to the objects, so rewards, observations, the Scene and rendering read what they read
with the other simulations. Supported: the three scenarios (straight, sine and circular lanes,
IDM/MOBIL drivers, the controlled ego vehicle, obstacles); what is not is refused with
``BatchedUnsupported``, naming the config key.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Sequence
from contextlib import contextmanager
from typing import Any

import numpy as np
from highway_env import utils
from highway_env.road.regulation import RegulatedRoad
from highway_env.vehicle.behavior import IDMVehicle
from highway_env.vehicle.controller import ControlledVehicle, MDPVehicle
from highway_env.vehicle.kinematics import Vehicle
from highway_env.vehicle.objects import Landmark, RoadObject

from telldrive.driving.fast import geometry, kernel
from telldrive.driving.fast import vehicles as fast_vehicles
from telldrive.driving.fast.road import (
    _ROUTE_PREDICTION,
    FastRegulatedRoad,
    FastRoad,
    FastRoadNetwork,
)

__all__ = ["BatchedUnsupported", "presimulate", "road_steps", "simulate"]

EPS = 1e-2  # highway_env.utils.not_zero
_QUARTER_PI = np.pi / 4
# np.power(x, y) with a scalar y takes these shortcuts (x*x for 2, ...) instead of pow()
_POWER_FAST = (-1.0, 0.0, 0.5, 1.0, 2.0)


KIND_NONE, KIND_IDM, KIND_CONTROLLED = 0, 1, 2


class BatchedUnsupported(ValueError):
    """The batched simulator cannot simulate this env exactly; the message names what."""


def _upstream(cls: type, name: str, *allowed: Any) -> bool:
    return getattr(cls, name, None) in allowed


_IDM_METHODS = {
    "act": (IDMVehicle.act, fast_vehicles.FastIDMMixin.act),
    "acceleration": (IDMVehicle.acceleration, fast_vehicles.FastIDMMixin.acceleration),
    "desired_gap": (IDMVehicle.desired_gap,),
    "change_lane_policy": (IDMVehicle.change_lane_policy,),
    "mobil": (IDMVehicle.mobil,),
    "step": (IDMVehicle.step,),
}
_CONTROLLED_METHODS = {
    "steering_control": (
        ControlledVehicle.steering_control,
        fast_vehicles.FastControlledMixin.steering_control,
    ),
    "follow_road": (ControlledVehicle.follow_road, fast_vehicles.FastControlledMixin.follow_road),
    "speed_control": (ControlledVehicle.speed_control,),
    "lane_distance_to": (
        RoadObject.lane_distance_to,
        fast_vehicles.FastControlledMixin.lane_distance_to,
    ),
    "on_state_update": (
        Vehicle.on_state_update,
        fast_vehicles.FastControlledMixin.on_state_update,
    ),
    "clip_actions": (Vehicle.clip_actions,),
}
_KIND_CACHE: dict[type, int | None] = {}


def vehicle_kind(cls: type) -> int | None:
    """KIND_IDM / KIND_CONTROLLED for classes that use upstream's behaviour, else None."""
    if cls in _KIND_CACHE:
        return _KIND_CACHE[cls]
    kind: int | None = None
    if issubclass(cls, ControlledVehicle) and all(
        _upstream(cls, n, *fns) for n, fns in _CONTROLLED_METHODS.items()
    ):
        if issubclass(cls, IDMVehicle):
            if all(_upstream(cls, n, *fns) for n, fns in _IDM_METHODS.items()):
                kind = KIND_IDM
        elif _upstream(cls, "act", MDPVehicle.act, ControlledVehicle.act) and _upstream(
            cls, "step", Vehicle.step
        ):
            kind = KIND_CONTROLLED
    _KIND_CACHE[cls] = kind
    return kind


def check_road(road: Any, where: str = "") -> None:
    """Raise ``BatchedUnsupported`` for what the batched simulator does not reproduce."""
    prefix = f"{where}: " if where else ""
    if type(road) not in (FastRoad, FastRegulatedRoad):
        raise BatchedUnsupported(
            f"{prefix}simulation 'batched' simulates highway-env's Road and RegulatedRoad, "
            f"not {type(road).__name__}"
        )
    if road.record_history:
        raise BatchedUnsupported(
            f"{prefix}simulation 'batched' does not record vehicle histories "
            "(show_trajectories must be false)"
        )
    if road.neighbour_vehicles_connected_lanes:
        raise BatchedUnsupported(
            f"{prefix}simulation 'batched' does not support neighbour_vehicles_connected_lanes"
        )
    if not isinstance(road.network, FastRoadNetwork):
        raise BatchedUnsupported(f"{prefix}the road network was not accelerated")
    table, _ = road.network._lane_table()
    if table.other:
        kinds = sorted({type(lane).__name__ for _, lane in table.other})
        raise BatchedUnsupported(
            f"{prefix}simulation 'batched' supports straight, sine and circular lanes, "
            f"not {', '.join(kinds)}"
        )
    for v in road.vehicles:
        if vehicle_kind(type(v)) is None:
            raise BatchedUnsupported(prefix + _unsupported_vehicle(v))


def _unsupported_vehicle(v: Any) -> str:
    return (
        f"simulation 'batched' cannot drive vehicles of class {type(v).__name__} "
        "(other_vehicles_type must be an IDMVehicle subclass that keeps upstream's behaviour)"
    )


class _Lanes:
    """The network's lanes as columns (shared by every env of a batch: same geometry)."""

    def __init__(self, network: FastRoadNetwork) -> None:
        table, indexes = network._lane_table()
        self.table = table
        self.indexes = list(indexes)
        self.column = {index: c for c, index in enumerate(self.indexes)}
        roads: dict[tuple[str, str], int] = {}
        self.road = np.array([roads.setdefault(ix[:2], len(roads)) for ix in self.indexes])
        self.length = np.array([lane.length for lane in table.lanes], dtype=float)
        self.end = np.array(
            [lane.length - lane.VEHICLE_LENGTH / 2 for lane in table.lanes], dtype=float
        )
        self.limit = np.array(
            [np.nan if lane.speed_limit is None else lane.speed_limit for lane in table.lanes],
            dtype=float,
        )
        self.width = np.array([lane.width_at(0) for lane in table.lanes], dtype=float)
        self.forbidden = np.array([bool(lane.forbidden) for lane in table.lanes])
        self.reach_end = np.array(
            [lane.length + lane.VEHICLE_LENGTH for lane in table.lanes], dtype=float
        )
        # network.side_lanes: the lanes id - 1 and id + 1 of the same road (-1: none)
        self.left = np.array(
            [self.column.get((f, t, i - 1), -1) if i > 0 else -1 for f, t, i in self.indexes]
        )
        self.right = np.array([self.column.get((f, t, i + 1), -1) for f, t, i in self.indexes])
        n, straight, circle = len(self.indexes), table.st_idx, table.ci_idx
        sine = straight[table.sine]
        # heading_at: straight lanes their heading; sine lanes add arctan(a*w*cos(w*s + phase))
        self.heading = _per_column(n, straight, table.st_heading)
        self.is_sine = _per_column(n, sine, True, fill=False)
        self.amp = _per_column(n, sine, table.sine_amp)
        self.puls = _per_column(n, sine, table.sine_puls)
        self.phase = _per_column(n, sine, table.sine_phase)
        self.any_sine = bool(self.is_sine.any())
        # straight and sine lanes: start, direction and lateral direction per column
        self.start = _per_column((n, 2), straight, table.st_start)
        self.dir = _per_column((n, 2), straight, table.st_dir)
        self.lat = _per_column((n, 2), straight, table.st_lat)
        # circular lanes: phi = direction * s / radius + start_phase; heading phi + pi/2 * dir
        self.c_center = _per_column((n, 2), circle, table.ci_center)
        self.is_circle = _per_column(n, circle, True, fill=False)
        self.c_dir = _per_column(n, circle, table.ci_dir)
        self.c_radius = _per_column(n, circle, table.ci_radius, fill=1.0)
        self.c_phase = _per_column(n, circle, table.ci_phase0)
        self.any_circle = bool(self.is_circle.any())
        # per column, for the kernels' lane positions (see fast/_compiled.route_points)
        kind = np.where(self.is_circle, 2, np.where(self.is_sine, 1, 0)).astype(np.int64)
        self.k_kind = kind
        self.k_origin = np.ascontiguousarray(
            np.where(self.is_circle[:, None], self.c_center, self.start)
        )
        self.k_a = np.where(self.is_circle, self.c_dir, self.puls)
        self.k_b = np.where(self.is_circle, self.c_radius, 1.0)
        self.k_c = np.where(self.is_circle, self.c_phase, self.phase)
        self.k_amp_puls = self.amp * self.puls

    def same_as(self, network: FastRoadNetwork) -> bool:
        table, indexes = network._lane_table()
        if table is self.table:
            return True
        return list(indexes) == self.indexes and all(
            np.array_equal(getattr(table, k), getattr(self.table, k))
            for k in (
                "st_start",
                "st_dir",
                "st_lat",
                "st_len",
                "sine_amp",
                "sine_puls",
                "sine_phase",
                "ci_center",
                "ci_radius",
                "ci_phase0",
                "ci_dir",
            )
        )

    def position_heading(self, col: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``lane.position(s, 0)`` and ``lane.heading_at(s)`` of lane column ``col`` at every s
        (any shape), evaluated per lane kind as upstream does."""
        pos = np.empty((*s.shape, 2))
        straight = ~(self.is_sine[col] | self.is_circle[col])
        for mask, sine in ((straight, False), (self.is_sine[col], True)):
            if not mask.any():
                continue
            c, sv = col[mask], s[mask]
            lateral: Any = 0
            if sine:
                lateral = (0 + self.amp[c] * np.sin(self.puls[c] * sv + self.phase[c]))[:, None]
            pos[mask] = self.start[c] + sv[:, None] * self.dir[c] + lateral * self.lat[c]
        circle = self.is_circle[col]
        if circle.any():
            c, sv = col[circle], s[circle]
            direction = self.c_dir[c]
            phi = direction * sv / self.c_radius[c] + self.c_phase[c]
            radius = (self.c_radius[c] - 0 * direction)[:, None]
            pos[circle] = self.c_center[c] + radius * np.stack([np.cos(phi), np.sin(phi)], -1)
        return pos, self.heading_at(col, s)

    def heading_at(self, col: np.ndarray, s: np.ndarray) -> np.ndarray:
        h = self.heading[col]
        if self.any_sine:
            sine = self.is_sine[col]
            if sine.any():
                a, w, p = self.amp[col[sine]], self.puls[col[sine]], self.phase[col[sine]]
                h = h.copy()
                h[sine] = h[sine] + np.arctan(a * w * np.cos(w * s[sine] + p))
        if self.any_circle:
            circle = self.is_circle[col]
            if circle.any():
                c = col[circle]
                direction = self.c_dir[c]
                phi = direction * s[circle] / self.c_radius[c] + self.c_phase[c]
                h = h.copy()
                h[circle] = phi + np.pi / 2 * direction
        return h


def _per_column(
    shape: int | tuple[int, int], cols: np.ndarray, values: Any, fill: float | bool = 0.0
) -> np.ndarray:
    """An array over the network's lane columns: ``values`` at ``cols``, ``fill`` elsewhere
    (bool when ``fill`` is)."""
    out = np.full(shape, fill, dtype=bool if isinstance(fill, bool) else float)
    out[cols] = values
    return out


def _not_zero(x: np.ndarray) -> np.ndarray:
    return np.where(np.abs(x) > EPS, x, np.where(x >= 0, EPS, -EPS))


def _clip(x: np.ndarray, low: Any, high: Any) -> np.ndarray:
    """``np.clip`` of each element as upstream's scalar call (NaN passes through)."""
    x = np.where(x < low, low, x)
    return np.where(x > high, high, x)


def _apart(
    c1: np.ndarray,
    h1: np.ndarray,
    l1: np.ndarray,
    w1: np.ndarray,
    c2: np.ndarray,
    h2: np.ndarray,
    l2: np.ndarray,
    w2: np.ndarray,
) -> np.ndarray:
    """Whether rectangles (centre (P, 2), heading, length, width) are apart by more than 1e-6
    along one of their four axes (the separating axis test, for filtering only)."""
    h = np.stack([h1, h2], axis=1)
    c, sn = np.cos(h), np.sin(h)
    u = np.stack([c, sn], axis=-1)  # (P, 2 rectangles, 2)
    nrm = np.stack([-sn, c], axis=-1)
    axes = np.concatenate([u, nrm], axis=1)  # (P, 4 axes, 2)
    half_l = np.stack([l1, l2], axis=1)[:, :, None] / 2
    half_w = np.stack([w1, w2], axis=1)[:, :, None] / 2
    radius = half_l * np.abs(np.einsum("prk,pak->pra", u, axes)) + half_w * np.abs(
        np.einsum("prk,pak->pra", nrm, axes)
    )
    centre = np.einsum("prk,pak->pra", np.stack([c1, c2], axis=1), axes)
    gap = np.maximum(
        centre[:, 1] - radius[:, 1] - (centre[:, 0] + radius[:, 0]),
        centre[:, 0] - radius[:, 0] - (centre[:, 1] + radius[:, 1]),
    )
    return np.asarray((gap > 1e-6).any(axis=1))


_PARAMS = (
    "ACC_MAX",
    "COMFORT_ACC_MAX",
    "COMFORT_ACC_MIN",
    "DISTANCE_WANTED",
    "TIME_WANTED",
    "DELTA",
    "POLITENESS",
    "LANE_CHANGE_MIN_ACC_GAIN",
    "LANE_CHANGE_MAX_BRAKING_IMPOSED",
    "LANE_CHANGE_DELAY",
)
_CONTROL = ("TAU_PURSUIT", "KP_LATERAL", "KP_HEADING", "KP_A", "MAX_STEERING_ANGLE")


_STATIC = (
    "valid",
    "vehicle",
    "searchable",
    "kind",
    "lane_change",
    "diagonal",
    "LENGTH",
    "WIDTH",
    "MAX_SPEED",
    "MIN_SPEED",
    *_PARAMS,
    *_CONTROL,
)
_DYNAMIC = (
    "steering",
    "acceleration",
    "x",
    "y",
    "heading",
    "speed",
    "lane",
    "target",
    "target_speed",
    "crashed",
    "timer",
    "has_impact",
    "impact_x",
    "impact_y",
)


def _static(o: Any, vehicle: bool) -> tuple[float, ...]:
    """An object's parameters (fixed once it drives: drawn when the env creates it), cached on
    the object."""
    cached = o.__dict__.get("_batched_static")
    if cached is not None and cached[0] == vehicle:
        return cached[1]
    kind = vehicle_kind(type(o)) if vehicle else None
    if vehicle and kind is None:
        raise BatchedUnsupported(_unsupported_vehicle(o))
    idm = kind == KIND_IDM
    row = (
        1.0,
        float(vehicle),
        float(not isinstance(o, Landmark)),
        float(kind or KIND_NONE),
        float(idm and o.enable_lane_change),
        o.diagonal,
        o.LENGTH,
        o.WIDTH,
        o.MAX_SPEED if vehicle else np.inf,
        o.MIN_SPEED if vehicle else -np.inf,
        *(getattr(o, name) if idm else 0.0 for name in _PARAMS),
        *(getattr(o, name) if vehicle else 0.0 for name in _CONTROL),
    )
    o.__dict__["_batched_static"] = (vehicle, row)
    return row


class Batch:
    """The state of every vehicle and object of ``envs`` as (E, V) arrays (V: the most slots)."""

    def __init__(self, envs: Sequence[Any]) -> None:
        self.envs = list(envs)
        self.roads = [env.road for env in self.envs]
        for k, road in enumerate(self.roads):
            if road.__dict__.get("_batched_checked") is not road.network:
                check_road(road, f"env {k}" if len(self.roads) > 1 else "")
                road.__dict__["_batched_checked"] = road.network
        lanes = self.roads[0].network.__dict__.get("_batched_lanes")
        if lanes is None:
            lanes = _Lanes(self.roads[0].network)
            self.roads[0].network.__dict__["_batched_lanes"] = lanes
        for k, road in enumerate(self.roads[1:], start=1):
            if road.network.__dict__.get("_batched_lanes") is lanes:
                continue
            if not lanes.same_as(road.network):
                raise BatchedUnsupported(
                    f"env {k}: a batch needs the same road network in all envs"
                )
            road.network.__dict__["_batched_lanes"] = lanes
        self.lanes = lanes
        self.objects: list[list[Any]] = [list(r.vehicles) + list(r.objects) for r in self.roads]
        self.nveh = [len(r.vehicles) for r in self.roads]
        E = len(self.envs)
        V = max(1, max(len(o) for o in self.objects))
        self.E, self.V = E, V
        self.p: dict[str, np.ndarray] = {}
        #: the target lane tuples as upstream holds them (ids may be numpy ints)
        self.targets: list[list[Any]] = [[None] * V for _ in range(E)]
        column = lanes.column
        static = np.zeros((E, V, len(_STATIC)))
        static[:, :, _STATIC.index("LENGTH")] = 5.0
        static[:, :, _STATIC.index("WIDTH")] = 2.0
        dynamic = np.zeros((E, V, len(_DYNAMIC)))
        dynamic[:, :, 2:4] = np.nan  # empty slots: no position
        for e, objs in enumerate(self.objects):
            nv = self.nveh[e]
            if objs:
                ids = tuple(map(id, objs))
                cached = self.roads[e].__dict__.get("_batched_static")
                if cached is None or cached[0] != ids or cached[2] != nv:
                    block = np.array([_static(o, i < nv) for i, o in enumerate(objs)])
                    cached = (ids, block, nv, objs)  # objs: keeps the ids' objects alive
                    self.roads[e].__dict__["_batched_static"] = cached
                static[e, : len(objs)] = cached[1]
                rows: list[tuple[Any, ...]] = []
                for i, o in enumerate(objs):
                    x, y = o.position
                    if i < nv:
                        impact = o.impact
                        self.targets[e][i] = o.target_lane_index
                        action = o.action
                        rows.append(
                            (
                                action.get("steering", 0.0),
                                action.get("acceleration", 0.0),
                                x,
                                y,
                                o.heading,
                                o.speed,
                                column[o.lane_index],
                                column[o.target_lane_index],
                                o.target_speed,
                                o.crashed,
                                getattr(o, "timer", 0.0),
                                impact is not None,
                                0.0 if impact is None else impact[0],
                                0.0 if impact is None else impact[1],
                            )
                        )
                    else:
                        rows.append((0, 0, x, y, o.heading, o.speed, 0, 0, 0, 0, 0, 0, 0, 0))
                dynamic[e, : len(objs)] = rows
        st = {name: static[:, :, k] for k, name in enumerate(_STATIC)}
        self.valid = st["valid"] > 0
        self.vehicle = st["vehicle"] > 0
        self.searchable = st["searchable"] > 0
        self.kind = st["kind"].astype(np.int8)
        self.lane_change = st["lane_change"] > 0
        self.diagonal, self.length, self.width = st["diagonal"], st["LENGTH"], st["WIDTH"]
        self.max_speed, self.min_speed = st["MAX_SPEED"], st["MIN_SPEED"]
        for name in _PARAMS + _CONTROL:
            self.p[name] = np.ascontiguousarray(st[name])
        dy = {name: dynamic[:, :, k] for k, name in enumerate(_DYNAMIC)}
        self.pos = np.ascontiguousarray(dynamic[:, :, 2:4])
        self.heading = np.ascontiguousarray(dy["heading"])
        self.speed = np.ascontiguousarray(dy["speed"])
        self.lane = dy["lane"].astype(np.intp)
        self.target = dy["target"].astype(np.intp)
        self.target_speed = np.ascontiguousarray(dy["target_speed"])
        self.crashed = dy["crashed"] > 0
        self.timer = np.ascontiguousarray(dy["timer"])
        self.has_impact = dy["has_impact"] > 0
        self.impact = np.ascontiguousarray(dynamic[:, :, 12:14])
        self.steer = np.ascontiguousarray(dy["steering"])  # the stored actions (Vehicle.act)
        self.acc = np.ascontiguousarray(dy["acceleration"])
        self.idm = self.kind == KIND_IDM
        self.regulated = any(isinstance(r, FastRegulatedRoad) for r in self.roads)
        #: the compiled kernels (fast/kernel.py), None: the numpy code
        self.kernels = kernel.kernels() if kernel.enabled() else None
        self.controlled = self.kind == KIND_CONTROLLED
        self.ab_sqrt2 = 2 * np.sqrt(-self.p["COMFORT_ACC_MAX"] * self.p["COMFORT_ACC_MIN"])
        self.delta_fast = np.isin(self.p["DELTA"], _POWER_FAST) & self.vehicle
        self.any_delta_fast = bool(self.delta_fast.any())
        self.slot = np.arange(V)
        self.e_idx = np.arange(E)[:, None]
        self.e_flat = np.repeat(np.arange(E), V)
        self.i_flat = np.tile(self.slot, E)
        self.veh_flat = self.vehicle.ravel()
        self.not_self = self.slot[:, None] != self.slot[None, :]
        # collision pairs as upstream loops them: a vehicle with every later slot
        self.pair_mask = (
            self.vehicle[:, :, None]
            & self.valid[:, None, :]
            & (self.slot[:, None] < self.slot[None, :])
        )

    # ---------------------------------------------------------------- one simulation step

    def _coordinates(self) -> None:
        """Every slot on every lane (s, lateral, on_lane) and its front and rear slot there."""
        t = self.lanes.table
        E, V = self.E, self.V
        s, r = t.coordinates_many(self.pos.reshape(-1, 2))
        self.s = s.reshape(E, V, -1)
        self.r = r.reshape(E, V, -1)
        k = self.kernels
        if k is not None:
            on = np.empty(s.shape, dtype=bool)
            k.on_lanes(s, r, self.searchable.ravel(), t.on_lateral, t.on_low, t.on_high, on)
            self.on = on.reshape(E, V, -1)
        else:
            self.on = (
                self.searchable[:, :, None]
                & (np.abs(self.r) <= t.on_lateral)
                & (self.s >= t.on_low)
                & (self.s < t.on_high)
            )
        self.cos_h, self.sin_h = np.cos(self.heading), np.sin(self.heading)
        self.direction = np.stack([self.cos_h, self.sin_h], axis=-1)
        self.velocity = self.speed[:, :, None] * self.direction

    def _neighbours(
        self, e: np.ndarray, i: np.ndarray, col: np.ndarray, rear: bool = False
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """Upstream's ``neighbour_vehicles(i, lane col)`` for each query (slots of env e): among
        the other slots on the lane, the front one has the smallest s >= s_i (the last of
        equal ones), the rear one the largest s < s_i (the first of equal ones); -1: none."""
        q = self.s[e[:, None], self.slot, col[:, None]]  # (Q, V): every slot's s on the lane
        on = self.on[e[:, None], self.slot, col[:, None]] & (self.slot != i[:, None])
        s_i = self.s[e, i, col][:, None]
        ahead = on & (s_i <= q)
        best = np.where(ahead, q, np.inf).min(axis=1, keepdims=True)
        last = ahead & (q == best)
        front = np.where(last.any(axis=1), self.V - 1 - np.argmax(last[:, ::-1], axis=1), -1)
        if not rear:
            return front, None
        behind = on & (q < s_i)
        best = np.where(behind, q, -np.inf).max(axis=1, keepdims=True)
        first = behind & (q == best)
        return front, np.where(first.any(axis=1), np.argmax(first, axis=1), -1)

    def _own(self, col: np.ndarray) -> np.ndarray:
        """s of every slot on the lane ``col[e, i]`` of the same slot."""
        return self.s[self.e_idx, self.slot, col]

    def _accelerations(
        self, e: np.ndarray, me: np.ndarray, ego: np.ndarray, front: np.ndarray
    ) -> np.ndarray:
        """``me.acceleration(ego_vehicle=ego, front_vehicle=front)`` element by element (slots of
        env e; -1: none): me's IDM parameters, ego's state, ego's lane; 0 where ego is not a
        vehicle."""
        p = self.p
        valid = ego >= 0
        ego = np.where(valid, ego, 0)
        valid &= self.vehicle[e, ego]
        lane = self.lane[e, ego]
        limit = self.lanes.limit[lane]
        target = self.target_speed[e, ego]
        target = np.where(np.isnan(limit), target, _clip(target, 0, limit))
        speed = self.speed[e, ego]
        amax = p["COMFORT_ACC_MAX"][e, me]
        base = np.where(speed < 0, 0.0, speed) / np.abs(_not_zero(target))
        powered = np.power(base, p["DELTA"][e, me])
        odd = self.delta_fast[e, me]
        if odd.any():  # upstream's scalar exponent takes np.power's shortcut for these
            for k in np.flatnonzero(odd):
                powered[k] = np.power(base[k], float(p["DELTA"][e[k], me[k]]))
        acceleration = amax * (1 - powered)
        has = valid & (front >= 0)
        if has.any():
            f = np.where(has, front, 0)
            d = self.s[e, f, lane] - self.s[e, ego, lane]
            dv = np.vecdot(self.velocity[e, ego] - self.velocity[e, f], self.direction[e, ego])
            d_star = (
                p["DISTANCE_WANTED"][e, me]
                + speed * p["TIME_WANTED"][e, me]
                + speed * dv / self.ab_sqrt2[e, me]
            )
            gap = np.power(d_star / _not_zero(d), 2)
            acceleration = np.where(has, acceleration - amax * gap, acceleration)
        return np.where(valid, acceleration, 0.0)

    def _own_accelerations(self, front: np.ndarray) -> np.ndarray:
        """``v.acceleration(v, front_vehicle=front[e, i])`` of every slot v (E, V)."""
        p, speed = self.p, self.speed
        limit = self.lanes.limit[self.lane]
        amax = p["COMFORT_ACC_MAX"]
        k = self.kernels
        if k is not None:
            base = np.empty(speed.shape)
            k.idm_free(speed, self.target_speed, limit, base)
        else:
            target = self.target_speed
            target = np.where(np.isnan(limit), target, _clip(target, 0, limit))
            base = np.where(speed < 0, 0.0, speed) / np.abs(_not_zero(target))
        powered = np.power(base, p["DELTA"])
        if self.any_delta_fast:
            for e, i in zip(*np.nonzero(self.delta_fast), strict=True):
                powered[e, i] = np.power(base[e, i], float(p["DELTA"][e, i]))
        if k is not None:
            acceleration = np.empty(speed.shape)
            k.idm_own(
                powered, amax, self.vehicle, front, self.lane, self.s, speed, self.cos_h,
                self.sin_h, p["DISTANCE_WANTED"], p["TIME_WANTED"], self.ab_sqrt2, k.use_fma,
                acceleration,
            )  # fmt: skip
            return acceleration
        acceleration = amax * (1 - powered)
        has = self.vehicle & (front >= 0)
        if has.any():
            f = np.where(has, front, 0)
            lane = self.lane
            d = self.s[self.e_idx, f, lane] - self._own(lane)
            dv = np.vecdot(self.velocity - self.velocity[self.e_idx, f], self.direction)
            d_star = p["DISTANCE_WANTED"] + speed * p["TIME_WANTED"] + speed * dv / self.ab_sqrt2
            gap = np.power(d_star / _not_zero(d), 2)
            acceleration = np.where(has, acceleration - amax * gap, acceleration)
        return acceleration

    def _set_target(self, e: int, i: int, index: Any) -> None:
        self.targets[e][i] = index
        self.target[e, i] = self.lanes.column[index]

    def _abort(self, e: int, i: int, seen: np.ndarray) -> None:
        """The lane-change abort rule of ``change_lane_policy`` for slot i (changing lanes):
        back to its lane if a vehicle on another lane is changing into the same lane within
        the desired gap ahead. ``seen``: the target lane of every slot as i would see it."""
        lanes = self.lanes
        lane_index = lanes.indexes[self.lane[e, i]]
        target_index = self.targets[e][i]
        if lane_index[:2] != target_index[:2]:
            return
        target = self.target[e, i]
        n = self.nveh[e]
        js = np.flatnonzero(
            (self.slot[:n] != i) & (self.lane[e, :n] != target) & (seen[:n] == target)
        )
        if not len(js):
            return
        lane = self.lane[e, i]
        d = self.s[e, js, lane] - self.s[e, i, lane]
        speed = self.speed[e, i]
        p = self.p
        dv = np.vecdot(self.velocity[e, i] - self.velocity[e, js], self.direction[e, i])
        d_star = (
            p["DISTANCE_WANTED"][e, i]
            + speed * p["TIME_WANTED"][e, i]
            + speed * dv / self.ab_sqrt2[e, i]
        )
        if ((d > 0) & (d < d_star)).any():
            self._set_target(e, i, lane_index)

    def _decide(self) -> None:
        """``follow_road`` and ``change_lane_policy`` of every vehicle, as if in upstream's
        order: road following at a lane's end and the abort rule as scalar code, MOBIL for every
        vehicle whose timer fired in one vectorized pass (it reads positions, speeds and lanes,
        which do not change while vehicles decide, and the deciding vehicle's own target)."""
        lanes = self.lanes
        acting = self.controlled | (self.idm & ~self.crashed)
        at_end = acting & (self._own(self.target) > lanes.end[self.target])
        before = self.target.copy()
        if at_end.any():
            for e, i in zip(*np.nonzero(at_end), strict=True):
                e, i = int(e), int(i)
                road = self.roads[e]
                self._set_target(
                    e,
                    i,
                    road.network.next_lane(
                        self.targets[e][i],
                        route=self.objects[e][i].route,
                        position=self.pos[e, i].copy(),
                        np_random=road.np_random,
                    ),
                )
        policy = self.idm & ~self.crashed & self.lane_change
        changing = policy & (self.lane != self.target)
        due = policy & ~changing & (self.p["LANE_CHANGE_DELAY"] < self.timer)
        if due.any():
            self.timer = np.where(due, 0.0, self.timer)
            self._mobil_all(due)
        if changing.any():
            # The abort rule reads the others' targets: after their own decision for the
            # vehicles before this one, before it for the ones after.
            after = self.target
            for e, i in zip(*np.nonzero(changing), strict=True):
                e, i = int(e), int(i)
                seen = np.where(self.slot < i, after[e], before[e])
                self._abort(e, i, seen)
                after = self.target

    def _mobil_all(self, due: np.ndarray) -> None:
        """``IDMVehicle.mobil`` for each side lane of every due vehicle, vectorized; the lane
        choice (the last side lane MOBIL accepts) and the route rule in vehicle order."""
        lanes, p = self.lanes, self.p
        de, di = np.nonzero(due)
        lane = self.lane[de, di]
        cands = []
        for side in (lanes.left, lanes.right):  # network.side_lanes order: id - 1, then id + 1
            col = side[lane]
            ok = col >= 0
            if ok.any():
                cands.append((de[ok], di[ok], col[ok]))
        if not cands:
            return
        e = np.concatenate([c[0] for c in cands])
        i = np.concatenate([c[1] for c in cands])
        col = np.concatenate([c[2] for c in cands])
        s, r = self.s[e, i, col], self.r[e, i, col]
        reachable = (
            ~lanes.forbidden[col]
            & (np.abs(r) <= 2 * lanes.width[col])
            & (s >= 0)
            & (s < lanes.reach_end[col])
            & ~(np.abs(self.speed[e, i]) < 1)
        )
        if not reachable.any():
            return
        e, i, col = e[reachable], i[reachable], col[reachable]
        own = self.lane[e, i]
        n = len(e)
        fronts, rears = self._neighbours(
            np.concatenate([e, e]), np.concatenate([i, i]), np.concatenate([col, own]), rear=True
        )
        assert rears is not None
        new_preceding, old_preceding = fronts[:n], fronts[n:]
        new_following, old_following = rears[:n], rears[n:]
        # the six accelerations MOBIL compares, in one vectorized call
        egos = np.concatenate([new_following, new_following, i, i, old_following, old_following])
        fronts = np.concatenate([new_preceding, i, new_preceding, old_preceding, i, old_preceding])
        a = self._accelerations(np.tile(e, 6), np.tile(i, 6), egos, fronts).reshape(6, n)
        new_following_a, new_following_pred_a, self_pred_a = a[0], a[1], a[2]
        self_a, old_following_a, old_following_pred_a = a[3], a[4], a[5]
        braking = p["LANE_CHANGE_MAX_BRAKING_IMPOSED"][e, i]
        safe = ~(new_following_pred_a < -braking)
        jerk = (
            self_pred_a
            - self_a
            + p["POLITENESS"][e, i]
            * (new_following_pred_a - new_following_a + old_following_pred_a - old_following_a)
        )
        gain = ~(jerk < p["LANE_CHANGE_MIN_ACC_GAIN"][e, i])
        unsafe_self = self_pred_a < -braking
        order = np.lexsort((np.arange(len(e)), i, e))  # by vehicle, then side-lane order
        for k in order.tolist():
            if not safe[k]:
                continue
            ek, ik = int(e[k]), int(i[k])
            route = self.objects[ek][ik].route
            if route and route[0][2] is not None:
                target_id = self.targets[ek][ik][2]
                if np.sign(lanes.indexes[col[k]][2] - target_id) != np.sign(
                    route[0][2] - target_id
                ):
                    continue
                if unsafe_self[k]:
                    continue
            elif not gain[k]:
                continue
            self._set_target(ek, ik, lanes.indexes[col[k]])

    def _act(self) -> None:
        self._coordinates()
        self._decide()
        if self.kernels is not None:
            self._act_compiled(self.kernels)
            return
        lanes, p = self.lanes, self.p
        acting = self.controlled | (self.idm & ~self.crashed)
        # steering_control(target_lane_index)
        tgt = self.target
        s_t = self._own(tgt)
        r_t = self.r[self.e_idx, self.slot, tgt]
        speed = self.speed
        lane_next = s_t + speed * p["TAU_PURSUIT"]
        future_heading = lanes.heading_at(tgt, lane_next)
        lateral_speed_command = -p["KP_LATERAL"] * r_t
        speed_nz = _not_zero(speed)
        heading_command = np.arcsin(_clip(lateral_speed_command / speed_nz, -1, 1))
        heading_ref = future_heading + _clip(heading_command, -_QUARTER_PI, _QUARTER_PI)
        heading_rate = p["KP_HEADING"] * geometry.wrap_to_pi(heading_ref - self.heading)
        slip = np.arcsin(_clip(self.length / 2 / speed_nz * heading_rate, -1, 1))
        steering = np.arctan(2 * np.tan(slip))
        max_steer = p["MAX_STEERING_ANGLE"]
        steering = _clip(steering, -max_steer, max_steer)
        # IDM on the current lane, and on the target lane while changing lanes
        e, i = self.e_flat, self.i_flat
        front = self._neighbours(e, i, self.lane.ravel())[0].reshape(self.E, self.V)
        acc = self._idm(front, tgt)
        acc = _clip(acc, -p["ACC_MAX"], p["ACC_MAX"])
        acc = np.where(self.controlled, p["KP_A"] * (self.target_speed - speed), acc)
        self.steer = np.where(acting, steering, self.steer)
        self.acc = np.where(acting, acc, self.acc)

    def _idm(self, front: np.ndarray, tgt: np.ndarray) -> np.ndarray:
        """IDM on the current lane, and the smaller one on the target lane while changing."""
        acc = self._own_accelerations(front)
        changing = self.idm & (self.lane != tgt)
        if changing.any():
            ce, ci = np.nonzero(changing)
            acc_t = self._accelerations(ce, ci, ci, self._neighbours(ce, ci, tgt[ce, ci])[0])
            acc[ce, ci] = np.where(acc_t < acc[ce, ci], acc_t, acc[ce, ci])
        return acc

    def _act_compiled(self, k: Any) -> None:
        """``_act``'s steering and accelerations by the kernels, the trigonometry numpy's."""
        p, speed, shape = self.p, self.speed, (self.E, self.V)
        tgt = self.target
        lane_next, arg, speed_nz = np.empty(shape), np.empty(shape), np.empty(shape)
        k.steer_a(
            self.s, self.r, tgt, speed, p["TAU_PURSUIT"], p["KP_LATERAL"], lane_next, arg,
            speed_nz,
        )  # fmt: skip
        future_heading = self.lanes.heading_at(tgt, lane_next)
        heading_command = np.arcsin(arg)
        k.steer_b(
            future_heading, heading_command, self.heading, p["KP_HEADING"], self.length,
            speed_nz, arg,
        )  # fmt: skip
        steering = np.arctan(2 * np.tan(np.arcsin(arg)))
        front = np.empty(shape, dtype=np.intp)
        k.fronts(self.s, self.on, self.lane, front)
        acc = self._idm(front, tgt)
        acting = self.controlled | (self.idm & ~self.crashed)
        k.act_finish(
            steering, p["MAX_STEERING_ANGLE"], acc, p["ACC_MAX"], self.controlled, p["KP_A"],
            self.target_speed, speed, acting, self.steer, self.acc,
        )  # fmt: skip

    def _regulate(self, dt: float) -> None:
        """``RegulatedRoad.step``'s road rules, every ``1 / dt / REGULATION_FREQUENCY`` steps,
        from the arrays (upstream's code on the vehicles it reads, written back first); the
        yielding they decide (target speeds) is read back."""
        for e, road in enumerate(self.roads):
            if not isinstance(road, FastRegulatedRoad):
                continue
            road.steps += 1
            if road.steps % int(1 / dt / road.REGULATION_FREQUENCY) == 0:
                if not self._enforce_road_rules(e, road):
                    self.store_env(e)
                    road.enforce_road_rules()  # upstream's (fast path's) own
                for i, o in enumerate(self.objects[e][: self.nveh[e]]):
                    self.target_speed[e, i] = o.target_speed

    def _enforce_road_rules(self, e: int, road: Any) -> bool:
        """``RegulatedRoad.enforce_road_rules`` with every vehicle's constant-speed prediction
        along its route computed in one pass and the conflict test of all pairs at once; the
        rectangle test of the pairs that come close, the priorities and the yielding stay
        upstream's own code, in upstream's order. False (nothing done) where a vehicle predicts
        otherwise or a lane is of another kind."""
        vehicles = road.vehicles
        if not vehicles:  # a warm-up before any vehicle spawned: upstream does nothing
            return True
        if any(
            type(v).predict_trajectory_constant_speed is not _ROUTE_PREDICTION for v in vehicles
        ):
            return False
        pred = self._predictions(e, road)
        if pred is None:
            return False
        positions, headings = pred
        n = len(vehicles)
        # Unfreeze previous yielding vehicles (upstream's loop, as it is). The objects are
        # written back only where upstream's code reads them: a vehicle's lane as it stops
        # yielding here, a conflicting pair's lanes, positions and headings below
        # (respect_priorities).
        for i, v in enumerate(vehicles):
            if getattr(v, "is_yielding", False):
                if v.yield_timer >= road.YIELD_DURATION * road.REGULATION_FREQUENCY:
                    self.store_env(e, (i,))
                    v.target_speed = v.lane.speed_limit
                    delattr(v, "color")
                    v.is_yielding = False
                else:
                    v.yield_timer += 1
        length = self.length[e, :n]
        k = self.kernels
        if k is not None:
            found = k.close_pairs(positions, np.ascontiguousarray(length), k.use_fma)
            ii, jj, tt = found[:, 0], found[:, 1], found[:, 2]
        else:
            delta = positions[None, :, :, :] - positions[:, None, :, :]  # [i, j] = p_j - p_i
            close = ~(np.sqrt(np.vecdot(delta, delta)) > length[:, None, None])
            close &= np.triu(np.ones((n, n), dtype=bool), 1)[:, :, None]
            ii, jj, tt = np.nonzero(close)
        pairs: dict[tuple[int, int], list[int]] = {}
        if len(ii):
            if k is not None:
                keep = np.empty(len(ii), dtype=bool)
                k.rectangles_may_meet(
                    positions, headings, found, np.ascontiguousarray(length),
                    np.ascontiguousarray(self.width[e, :n]), keep,
                )  # fmt: skip
            else:
                keep = self._rectangles_may_meet(positions, headings, ii, jj, tt, length, e)
            for i, j, t in zip(
                ii[keep].tolist(), jj[keep].tolist(), tt[keep].tolist(), strict=True
            ):
                pairs.setdefault((i, j), []).append(t)
        for (i, j), steps in sorted(pairs.items()):
            v1, v2 = vehicles[i], vehicles[j]
            if not any(
                utils.rotated_rectangles_intersect(
                    (positions[i, t], 1.5 * v1.LENGTH, 0.9 * v1.WIDTH, headings[i, t]),
                    (positions[j, t], 1.5 * v2.LENGTH, 0.9 * v2.WIDTH, headings[j, t]),
                )
                for t in steps
            ):
                continue
            self.store_env(e, (i, j))
            yielding = RegulatedRoad.respect_priorities(v1, v2)
            if (
                yielding is not None
                and isinstance(yielding, ControlledVehicle)
                and not isinstance(yielding, MDPVehicle)
            ):
                yielding.color = road.YIELDING_COLOR
                yielding.target_speed = 0
                yielding.is_yielding = True
                yielding.yield_timer = 0
        return True

    def _predictions(self, e: int, road: Any) -> tuple[np.ndarray, np.ndarray] | None:
        """``v.predict_trajectory_constant_speed(np.arange(0.25, 3, 0.25))`` of every vehicle of
        env e (ControlledVehicle's: along its route at constant speed), all at once."""
        lanes, network = self.lanes, road.network
        times = np.arange(0.25, 3, 0.25)  # is_conflict_possible(horizon=3, step=0.25)
        n = self.nveh[e]
        routes: list[list[int]] = []
        for i, v in enumerate(road.vehicles):
            current = lanes.indexes[self.lane[e, i]]
            cols = []
            for index in v.route or [current]:
                if index[2] is None:  # position_heading_along_route's hypothesis
                    _from, _to, _id = current
                    index = (index[0], index[1], _id if _id < len(network.graph[_from][_to]) else 0)
                col = lanes.column.get(index)
                if col is None:
                    return None
                cols.append(col)
            routes.append(cols)
        depth = max(len(r) for r in routes)
        table = np.array([r + [r[-1]] * (depth - len(r)) for r in routes], dtype=np.intp)
        count = np.array([len(r) for r in routes])
        idx = np.arange(n)
        s0 = self.s[e, idx, self.lane[e, :n]]  # v.lane.local_coordinates(v.position)[0]
        s = s0[:, None] + self.speed[e, :n][:, None] * times
        k = self.kernels
        if k is not None:
            col = np.empty(s.shape, dtype=np.intp)
            k.predict_walk(table, count, lanes.length, s, col)
            return self._lane_points(k, col, s)
        k = np.zeros(s.shape, dtype=np.intp)
        for step in range(depth - 1):
            length = lanes.length[table[:, step]][:, None]
            move = (k == step) & (step < count - 1)[:, None] & (s > length)
            if not move.any():
                break
            s = np.where(move, s - length, s)
            k = np.where(move, step + 1, k)
        col = np.take_along_axis(table, k, axis=1)
        return lanes.position_heading(col, s)

    def _lane_points(self, k: Any, col: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``_Lanes.position_heading(col, s)`` by the kernels (the trigonometry numpy's)."""
        lanes = self.lanes
        shape = s.shape
        c, sv = col.ravel(), s.ravel()
        arg = np.empty(sv.shape)
        k.route_args(sv, c, lanes.k_kind, lanes.k_a, lanes.k_b, lanes.k_c, arg)
        cos_arg, sin_arg = np.cos(arg), np.sin(arg)
        pos = np.empty((sv.size, 2))
        k.route_points(
            sv, c, lanes.k_kind, lanes.k_origin, lanes.dir, lanes.lat, lanes.amp, lanes.c_dir,
            lanes.c_radius, cos_arg, sin_arg, 0.0, pos,
        )  # fmt: skip
        atan = np.arctan(lanes.k_amp_puls[c] * cos_arg) if lanes.any_sine else arg
        heading = np.empty(sv.shape)
        k.route_headings(c, lanes.k_kind, lanes.heading, lanes.c_dir, arg, atan, heading)
        return pos.reshape(*shape, 2), heading.reshape(shape)

    def _rectangles_may_meet(
        self,
        positions: np.ndarray,
        headings: np.ndarray,
        i: np.ndarray,
        j: np.ndarray,
        t: np.ndarray,
        length: np.ndarray,
        e: int,
    ) -> np.ndarray:
        """False where upstream's ``rotated_rectangles_intersect`` of the regulation's
        rectangles (1.5 L x 0.9 W) of i and j at time t cannot be true.

        Upstream tests the corners of one rectangle (turned by its heading) against the other
        rotated the other way (``point_in_rotated_rectangle`` turns ``point - center`` by
        +angle): both orders are ruled out when those rectangles are apart by more than a
        margin along one of their axes."""
        width = self.width[e, : len(length)]
        c1, c2 = positions[i, t], positions[j, t]
        h1, h2 = headings[i, t], headings[j, t]
        l1, l2 = 1.5 * length[i], 1.5 * length[j]
        w1, w2 = 0.9 * width[i], 0.9 * width[j]
        first = _apart(c1, h1, l1, w1, c2, -h2, l2, w2)
        second = _apart(c2, h2, l2, w2, c1, -h1, l1, w1)
        return ~(first & second)

    def _step(self, dt: float) -> None:
        if self.regulated:
            self._regulate(dt)
        if self.kernels is not None:
            self._step_compiled(self.kernels, dt)
            return
        veh = self.vehicle
        self.timer = np.where(self.idm, self.timer + dt, self.timer)
        crashed = self.crashed
        steer = np.where(crashed, 0.0, self.steer)
        speed = self.speed
        acc = np.where(crashed, -1.0 * speed, self.acc)
        acc = np.where(
            speed > self.max_speed,
            np.minimum(acc, 1.0 * (self.max_speed - speed)),
            np.where(speed < self.min_speed, np.maximum(acc, 1.0 * (self.min_speed - speed)), acc),
        )
        self.steer, self.acc = steer, acc
        beta = np.arctan(1 / 2 * np.tan(steer))
        angle = self.heading + beta
        v = speed[:, :, None] * np.stack([np.cos(angle), np.sin(angle)], axis=-1)
        pos = self.pos + v * dt
        impact = self.has_impact
        if impact.any():
            pos = np.where(impact[:, :, None], pos + self.impact, pos)
            self.crashed = crashed | impact
            self.has_impact = np.zeros_like(impact)
        self.pos = np.where(veh[:, :, None], pos, self.pos)
        heading = self.heading + speed * np.sin(beta) / (self.length / 2) * dt
        self.heading = np.where(veh, heading, self.heading)
        self.speed = np.where(veh, speed + acc * dt, speed)
        # on_state_update: the closest lane of every vehicle
        m = self.veh_flat
        lane = self.lane.ravel().copy()
        lane[m] = self.lanes.table.closest_many(self.pos.reshape(-1, 2)[m], self.heading.ravel()[m])
        self.lane = lane.reshape(self.E, self.V)
        self._collide(dt)

    def _step_compiled(self, k: Any, dt: float) -> None:
        """``_step`` by the kernels (in place), the trigonometry numpy's."""
        k.step_a(
            self.steer, self.acc, self.crashed, self.speed, self.max_speed, self.min_speed,
            self.idm, self.timer, dt,
        )  # fmt: skip
        beta = np.arctan(1 / 2 * np.tan(self.steer))
        angle = self.heading + beta
        k.step_b(
            self.pos[:, :, 0], self.pos[:, :, 1], self.heading, self.speed, self.acc,
            np.sin(beta), np.cos(angle), np.sin(angle), self.length, self.vehicle,
            self.has_impact, self.impact, self.crashed, dt,
        )  # fmt: skip
        m = self.veh_flat
        lane = self.lane.ravel().copy()
        lane[m] = self.lanes.table.closest_many(self.pos.reshape(-1, 2)[m], self.heading.ravel()[m])
        self.lane = lane.reshape(self.E, self.V)
        self._collide(dt)

    def _collide(self, dt: float) -> None:
        """``Road.step``'s collision loop (each vehicle with the later vehicles, then the
        objects): upstream's sphere pre-check for all pairs at once, then a rectangle test with
        a margin; the pairs neither rules out go to upstream's ``handle_collisions``, in
        upstream's order."""
        k = self.kernels
        if k is not None:
            pairs = k.near_pairs(
                np.ascontiguousarray(self.pos[:, :, 0]), np.ascontiguousarray(self.pos[:, :, 1]),
                self.diagonal, self.speed, self.vehicle, self.valid, dt, k.use_fma,
            )  # fmt: skip
            if not len(pairs):
                return
            e, i, j = pairs[:, 0], pairs[:, 1], pairs[:, 2]
        else:
            d = self.pos[:, None, :, :] - self.pos[:, :, None, :]  # [e, i, j] = p_j - p_i
            dist = np.sqrt(np.vecdot(d, d))  # np.linalg.norm of a 2-vector
            reach = (self.diagonal[:, :, None] + self.diagonal[:, None, :]) / 2
            reach = reach + self.speed[:, :, None] * dt
            near = ~(dist > reach) & self.pair_mask
            if not near.any():
                return
            e, i, j = np.nonzero(near)
        keep = self._maybe_touching(e, i, j, dt)
        for q in np.flatnonzero(keep).tolist():
            self._collide_pair(int(e[q]), int(i[q]), int(j[q]), dt)

    def _maybe_touching(self, e: np.ndarray, i: np.ndarray, j: np.ndarray, dt: float) -> np.ndarray:
        """False where the two rectangles, i's swept by the pair's relative displacement over
        dt, are apart by more than a margin along one of their four axes (upstream's polygon
        test then finds neither an intersection nor a future one)."""
        h = np.stack([self.heading[e, i], self.heading[e, j]], axis=1)  # (P, 2)
        c, sn = np.cos(h), np.sin(h)
        u = np.stack([c, sn], axis=-1)  # (P, 2 rects, 2): heading directions
        n = np.stack([-sn, c], axis=-1)  # normals
        axes = np.concatenate([u, n], axis=1)  # (P, 4, 2)
        half_l = np.stack([self.length[e, i], self.length[e, j]], axis=1)[:, :, None] / 2
        half_w = np.stack([self.width[e, i], self.width[e, j]], axis=1)[:, :, None] / 2
        # radius of each rectangle projected on each axis: (P, 2 rects, 4 axes)
        radius = half_l * np.abs(np.einsum("prk,pak->pra", u, axes)) + half_w * np.abs(
            np.einsum("prk,pak->pra", n, axes)
        )
        centre = np.einsum("prk,pak->pra", np.stack([self.pos[e, i], self.pos[e, j]], 1), axes)
        speed = np.stack([self.speed[e, i], self.speed[e, j]], axis=1)[:, :, None]
        disp = ((speed * u)[:, 0] - (speed * u)[:, 1]) * dt  # (P, 2)
        sweep = np.einsum("pk,pak->pa", disp, axes)
        low_i = centre[:, 0] - radius[:, 0] + np.minimum(sweep, 0)
        high_i = centre[:, 0] + radius[:, 0] + np.maximum(sweep, 0)
        gap = np.maximum(centre[:, 1] - radius[:, 1] - high_i, low_i - centre[:, 1] - radius[:, 1])
        return ~(gap > 1e-6).any(axis=1)

    def _sync_object(self, e: int, i: int) -> Any:
        o = self.objects[e][i]
        o.position[:] = self.pos[e, i]
        o.heading = self.heading[e, i]
        o.speed = self.speed[e, i]
        if self.vehicle[e, i]:
            o.crashed = bool(self.crashed[e, i])
            o.impact = self.impact[e, i].copy() if self.has_impact[e, i] else None
        return o

    def _read_object(self, e: int, i: int, o: Any) -> None:
        if self.vehicle[e, i]:
            self.crashed[e, i] = o.crashed
            if o.impact is not None:
                self.has_impact[e, i] = True
                self.impact[e, i] = o.impact
            else:
                self.has_impact[e, i] = False

    def _collide_pair(self, e: int, i: int, j: int, dt: float) -> None:
        a, b = self._sync_object(e, i), self._sync_object(e, j)
        a.handle_collisions(b, dt)
        self._read_object(e, i, a)
        self._read_object(e, j, b)

    # ---------------------------------------------------------------- back to the objects

    def store(self) -> None:
        """Write the arrays back to the road's vehicles (what rewards, observations and
        rendering read)."""
        for e in range(self.E):
            self.store_env(e)

    def store_env(self, e: int, slots: Iterable[int] | None = None) -> None:
        """Env e's vehicles written back (only ``slots``, when given)."""
        indexes = self.lanes.indexes
        objs = self.objects[e]
        network = self.roads[e].network
        for i in range(self.nveh[e]) if slots is None else slots:
            o = objs[i]
            o.position[:] = self.pos[e, i]
            o.heading = self.heading[e, i]
            o.speed = self.speed[e, i]
            col = int(self.lane[e, i])
            o.lane_index = indexes[col]
            o.lane = network.get_lane(o.lane_index)
            o.target_lane_index = self.targets[e][i]
            o.crashed = bool(self.crashed[e, i])
            o.impact = self.impact[e, i].copy() if self.has_impact[e, i] else None
            o.action = {
                "steering": float(self.steer[e, i]),
                "acceleration": float(self.acc[e, i]),
            }
            if self.idm[e, i]:
                o.timer = float(self.timer[e, i])


def simulate(envs: Sequence[Any], actions: Sequence[Any]) -> None:
    """``AbstractEnv._simulate(action)`` of every env, all stepped as one batch.

    The envs must share a scenario and its frequencies; each env's ego meta-action is applied
    by the env's own action type first, as upstream does at the first simulation step.
    """
    if not envs:
        return
    freqs = {(env.config["simulation_frequency"], env.config["policy_frequency"]) for env in envs}
    if len(freqs) != 1:
        raise BatchedUnsupported("a batch needs the same simulation and policy frequencies")
    sim_f, pol_f = freqs.pop()
    frames = int(sim_f // pol_f)
    for env, action in zip(envs, actions, strict=True):
        if env.steps % frames:
            # upstream would apply the action at a later simulation step of this policy step
            raise BatchedUnsupported(
                f"simulation 'batched' steps whole policy steps; the env is at simulation step "
                f"{env.steps}, not a multiple of {frames} (simulation_frequency changed?)"
            )
        if action is not None and not env.config["manual_control"]:
            env.action_type.act(action)
    batch = Batch(envs)
    dt = 1 / sim_f
    with np.errstate(invalid="ignore", divide="ignore"):  # empty slots hold NaN
        for _ in range(frames):
            batch._act()
            batch._step(dt)
    batch.store()
    for env in envs:
        env.steps += frames
        env.enable_auto_render = False


@contextmanager
def road_steps(env: Any) -> Iterator[None]:
    """Within: the env's ``road.act()`` / ``road.step(dt)`` pairs (a scenario's warm-up at reset,
    before the ego vehicle drives) run on this simulator, one batch for consecutive steps, the
    state written back to the objects after each step. A step after the road's vehicles or
    objects changed loads them anew."""
    road = env.road
    state: dict[str, Any] = {"batch": None, "ids": None, "acted": False}

    def act() -> None:
        state["acted"] = True

    def step(dt: float) -> None:
        ids = (*map(id, road.vehicles), None, *map(id, road.objects))
        batch = state["batch"]
        if batch is None or state["ids"] != ids:
            batch = Batch([env])
            state.update(batch=batch, ids=ids)
        with np.errstate(invalid="ignore", divide="ignore"):
            if state["acted"]:
                batch._act()
            batch._step(dt)
        batch.store()
        state["acted"] = False

    road.act, road.step = act, step
    try:
        yield
    finally:
        del road.act, road.step


def _unwrapped(env: Any) -> Any:
    return getattr(env, "unwrapped", env)


def presimulate(envs: Sequence[Any], actions: Sequence[Any]) -> None:
    """Simulate one policy step of every env as one batch; each env's next ``step(action)`` (the
    same action, through its wrappers) then only observes, rewards and reports."""
    raw = [_unwrapped(env) for env in envs]
    simulate(raw, actions)
    for env in raw:
        env._presimulated = True
