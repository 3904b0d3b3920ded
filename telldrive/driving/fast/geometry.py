"""Lane geometry over many points at once, bit-identical to highway-env's per-point code.

highway-env computes ``np.dot(delta, direction)`` on 2-vectors, which goes through BLAS (and may
use fused multiply-adds); ``np.vecdot`` runs the same dot kernel row by row, so it reproduces
those values exactly where ``dx * ux + dy * uy`` would not. ``np.linalg.norm`` of a 2-vector is
``sqrt(x.dot(x))``, so it is ``sqrt(vecdot(d, d))`` here. Every other expression follows the
upstream evaluation order.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from highway_env.road.lane import AbstractLane, CircularLane, SineLane, StraightLane

from telldrive.driving.fast import kernel

PI = np.pi
TWO_PI = 2 * np.pi


def wrap_to_pi(x: Any) -> Any:
    """``highway_env.utils.wrap_to_pi``, elementwise."""
    return ((x + PI) % TWO_PI) - PI


def supported(lane: AbstractLane) -> bool:
    return type(lane) in (StraightLane, SineLane, CircularLane)


def local_coordinates(lane: AbstractLane, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``lane.local_coordinates`` of every row of ``points`` (shape (n, 2))."""
    kind = type(lane)
    if kind is StraightLane or kind is SineLane:
        delta = points - lane.start
        s = np.vecdot(delta, lane.direction)
        r = np.vecdot(delta, lane.direction_lateral)
        if kind is SineLane:
            r = r - lane.amplitude * np.sin(lane.pulsation * s + lane.phase)
        return s, r
    if kind is CircularLane:
        c: Any = lane
        delta = points - c.center
        phi = np.arctan2(delta[:, 1], delta[:, 0])
        phi = c.start_phase + wrap_to_pi(phi - c.start_phase)
        rad = np.sqrt(np.vecdot(delta, delta))
        s = c.direction * (phi - c.start_phase) * c.radius
        r = c.direction * (c.radius - rad)
        return s, r
    raise TypeError(f"no vectorized geometry for {kind.__name__}")


class LaneTable:
    """All lanes of a network, stacked by kind, for the closest-lane search of one point."""

    def __init__(self, lanes: list[AbstractLane]) -> None:
        self.size = len(lanes)
        self.lanes = lanes
        # id(lane) -> column, for the lanes of the kinds computed here
        self.col = {id(lane): i for i, lane in enumerate(lanes) if supported(lane)}
        # upstream's on_lane(margin=1) bounds, evaluated as there (widths are constant here)
        self.on_lateral = np.array(
            [lane.width_at(0) / 2 + 1 if supported(lane) else np.nan for lane in lanes]
        )
        self.on_low = np.array([-lane.VEHICLE_LENGTH for lane in lanes], dtype=float)
        self.on_high = np.array([lane.length + lane.VEHICLE_LENGTH for lane in lanes], dtype=float)
        st = [i for i, lane in enumerate(lanes) if type(lane) in (StraightLane, SineLane)]
        ci = [i for i, lane in enumerate(lanes) if type(lane) is CircularLane]
        self.other = [(i, lane) for i, lane in enumerate(lanes) if not supported(lane)]
        self.st_idx = np.array(st, dtype=np.intp)
        sl: list[Any] = [lanes[i] for i in st]
        self.st_start = np.array([lane.start for lane in sl], dtype=float).reshape(-1, 2)
        self.st_dir = np.array([lane.direction for lane in sl], dtype=float).reshape(-1, 2)
        self.st_lat = np.array([lane.direction_lateral for lane in sl], dtype=float).reshape(-1, 2)
        self.st_len = np.array([lane.length for lane in sl], dtype=float)
        self.st_heading = np.array([lane.heading for lane in sl], dtype=float)
        sine = [k for k, lane in enumerate(sl) if type(lane) is SineLane]
        self.sine = np.array(sine, dtype=np.intp)
        self.sine_amp = np.array([sl[k].amplitude for k in sine], dtype=float)
        self.sine_puls = np.array([sl[k].pulsation for k in sine], dtype=float)
        self.sine_phase = np.array([sl[k].phase for k in sine], dtype=float)
        self.ci_idx = np.array(ci, dtype=np.intp)
        cl: list[Any] = [lanes[i] for i in ci]
        self.ci_center = np.array([lane.center for lane in cl], dtype=float).reshape(-1, 2)
        self.ci_radius = np.array([lane.radius for lane in cl], dtype=float)
        self.ci_phase0 = np.array([lane.start_phase for lane in cl], dtype=float)
        self.ci_dir = np.array([lane.direction for lane in cl], dtype=float)
        self.ci_len = np.array([lane.length for lane in cl], dtype=float)
        # for the compiled kernels (kernel.py): per column, contiguous
        self.length = np.array([lane.length for lane in lanes], dtype=float)
        self.st_cols = np.ascontiguousarray(self.st_idx)
        self.ci_cols = np.ascontiguousarray(self.ci_idx)
        self.sine_cols = self.st_idx[self.sine] if len(self.sine) else self.sine
        self.sine_amp_puls = self.sine_amp * self.sine_puls

    def _compiled(self) -> Any:
        """The compiled kernels, where they run for this table (no lanes of other kinds)."""
        if self.other or not kernel.enabled():
            return None
        return kernel.kernels()

    def _geometry(
        self, k: Any, points: np.ndarray, heading: bool
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """s, lateral and (with ``heading``) lane heading of n points on every lane, (n, L),
        by the kernels: the values of ``coordinates_many`` / ``distances_many``."""
        n = points.shape[0]
        px = np.ascontiguousarray(points[:, 0], dtype=np.float64)
        py = np.ascontiguousarray(points[:, 1], dtype=np.float64)
        s = np.empty((n, self.size))
        r = np.empty((n, self.size))
        h = np.empty((n, self.size))
        if len(self.st_idx):
            k.straight(
                px, py, self.st_start, self.st_dir, self.st_lat, self.st_heading,
                self.st_cols, k.use_fma, s, r, h,
            )  # fmt: skip
            if len(self.sine):
                c = self.sine_cols
                arg = self.sine_puls * s[:, c] + self.sine_phase
                r[:, c] = r[:, c] - self.sine_amp * np.sin(arg)
                if heading:
                    h[:, c] = h[:, c] + np.arctan(self.sine_amp_puls * np.cos(arg))
        if len(self.ci_idx):
            phi = np.arctan2(py[:, None] - self.ci_center[:, 1], px[:, None] - self.ci_center[:, 0])
            k.circle(
                px, py, self.ci_center, self.ci_radius, self.ci_phase0, self.ci_dir,
                self.ci_cols, phi, k.use_fma, s, r, h,
            )  # fmt: skip
        return s, r, h

    def closest_many(self, positions: np.ndarray, headings: np.ndarray) -> np.ndarray:
        """``argmin`` over the lanes of ``distances_many(positions, headings)``: (n,) columns."""
        k = self._compiled()
        if k is None:
            return np.argmin(self.distances_many(positions, headings), axis=1)
        s, r, h = self._geometry(k, positions, heading=True)
        out = np.empty(positions.shape[0], dtype=np.intp)
        k.closest(s, r, self.length, h, np.ascontiguousarray(headings, dtype=np.float64), True, out)
        return out

    def distances(self, position: np.ndarray, heading: float | None) -> np.ndarray:
        """``lane.distance_with_heading(position, heading)`` of every lane, in network order."""
        if self.other:
            out = np.empty(self.size)
            for i, lane in self.other:
                out[i] = lane.distance_with_heading(position, heading)
            if self.size > len(self.other):
                many = self.distances_many(
                    np.asarray(position, dtype=np.float64).reshape(1, 2),
                    None if heading is None else np.array([heading], dtype=np.float64),
                    skip_other=True,
                )[0]
                mask = np.ones(self.size, dtype=bool)
                mask[[i for i, _ in self.other]] = False
                out[mask] = many[mask]
            return out
        return self.distances_many(
            np.asarray(position, dtype=np.float64).reshape(1, 2),
            None if heading is None else np.array([heading], dtype=np.float64),
        )[0]

    def coordinates_many(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``lane.local_coordinates`` of n points (n, 2) on every lane: s and lateral (n, lanes);
        NaN on lanes of other kinds."""
        k = self._compiled()
        if k is not None:
            s, r, _ = self._geometry(k, points, heading=False)
            return s, r
        n = points.shape[0]
        s = np.full((n, self.size), np.nan)
        r = np.full((n, self.size), np.nan)
        pts = points[:, None, :]
        if len(self.st_idx):
            delta = pts - self.st_start
            ss = np.vecdot(delta, self.st_dir)
            rr = np.vecdot(delta, self.st_lat)
            if len(self.sine):
                k = self.sine
                rr[:, k] = rr[:, k] - self.sine_amp * np.sin(
                    self.sine_puls * ss[:, k] + self.sine_phase
                )
            s[:, self.st_idx] = ss
            r[:, self.st_idx] = rr
        if len(self.ci_idx):
            delta = pts - self.ci_center
            phi = np.arctan2(delta[..., 1], delta[..., 0])
            phi = self.ci_phase0 + wrap_to_pi(phi - self.ci_phase0)
            rad = np.sqrt(np.vecdot(delta, delta))
            s[:, self.ci_idx] = self.ci_dir * (phi - self.ci_phase0) * self.ci_radius
            r[:, self.ci_idx] = self.ci_dir * (self.ci_radius - rad)
        return s, r

    def distances_many(
        self, positions: np.ndarray, headings: np.ndarray | None, skip_other: bool = False
    ) -> np.ndarray:
        """Distances of n points (n, 2) with their headings (n,) to every lane: (n, lanes)."""
        n = positions.shape[0]
        out = np.empty((n, self.size))
        pts = positions[:, None, :]
        hd = None if headings is None else headings[:, None]
        if len(self.st_idx):
            delta = pts - self.st_start
            s = np.vecdot(delta, self.st_dir)
            r = np.vecdot(delta, self.st_lat)
            lane_heading = np.broadcast_to(self.st_heading, s.shape)
            if len(self.sine):
                k = self.sine
                arg_s = self.sine_puls * s[:, k] + self.sine_phase
                r = r.copy()
                r[:, k] = r[:, k] - self.sine_amp * np.sin(arg_s)
                if hd is not None:
                    lane_heading = lane_heading.copy()
                    lane_heading[:, k] = lane_heading[:, k] + np.arctan(
                        self.sine_amp * self.sine_puls * np.cos(arg_s)
                    )
            out[:, self.st_idx] = self._combine(s, r, self.st_len, lane_heading, hd)
        if len(self.ci_idx):
            delta = pts - self.ci_center
            phi = np.arctan2(delta[..., 1], delta[..., 0])
            phi = self.ci_phase0 + wrap_to_pi(phi - self.ci_phase0)
            rad = np.sqrt(np.vecdot(delta, delta))
            s = self.ci_dir * (phi - self.ci_phase0) * self.ci_radius
            r = self.ci_dir * (self.ci_radius - rad)
            ci_heading = None
            if hd is not None:
                psi = self.ci_dir * s / self.ci_radius + self.ci_phase0
                ci_heading = psi + PI / 2 * self.ci_dir
            out[:, self.ci_idx] = self._combine(s, r, self.ci_len, ci_heading, hd)
        if not skip_other:
            for i, lane in self.other:
                for row in range(n):
                    out[row, i] = lane.distance_with_heading(
                        positions[row], None if headings is None else headings[row]
                    )
        return out

    @staticmethod
    def _combine(
        s: np.ndarray,
        r: np.ndarray,
        length: np.ndarray,
        lane_heading: np.ndarray | None,
        heading: np.ndarray | None,
    ) -> np.ndarray:
        d = np.abs(r) + np.maximum(s - length, 0) + np.maximum(0 - s, 0)
        if heading is None or lane_heading is None:
            return d
        return d + 1.0 * np.abs(wrap_to_pi(heading - lane_heading))


def positions(lane: AbstractLane, longitudinal: np.ndarray, lateral: float) -> np.ndarray:
    """``lane.position(s, lateral)`` of every s, (n, 2), evaluated as upstream does per point."""
    kind = type(lane)
    s = longitudinal[:, None]
    if kind is StraightLane or kind is SineLane:
        lat: Any = lateral
        if kind is SineLane:
            sl: Any = lane
            lat = lateral + sl.amplitude * np.sin(sl.pulsation * longitudinal + sl.phase)
            lat = lat[:, None]
        return lane.start + s * lane.direction + lat * lane.direction_lateral
    if kind is CircularLane:
        c: Any = lane
        phi = c.direction * longitudinal / c.radius + c.start_phase
        return c.center + (c.radius - lateral * c.direction) * np.stack(
            [np.cos(phi), np.sin(phi)], axis=-1
        )
    raise TypeError(f"no vectorized geometry for {kind.__name__}")


def positions_along_route(
    network: Any, route: list[Any], longitudinal: np.ndarray, lateral: float = 0.0
) -> np.ndarray:
    """``network.position_heading_along_route(route, s, lateral, route[0])[0]`` of every s, for a
    route whose lane ids are all given: the same lane lengths subtracted in the same order."""
    k = kernel.kernels() if kernel.enabled() else None
    if k is not None:
        table = _route_table(network, route)
        if table is not None:
            return _route_positions(k, table, longitudinal, lateral)
    lanes = [network.get_lane(index) for index in route]
    if not all(supported(lane) for lane in lanes):
        return np.array(
            [
                network.position_heading_along_route(route, s, lateral, route[0])[0]
                for s in longitudinal
            ]
        ).reshape(-1, 2)
    s = np.array(longitudinal, dtype=np.float64)
    k = np.zeros(s.shape, dtype=np.intp)
    for step, lane in enumerate(lanes[:-1]):
        move = (k == step) & (s > lane.length)
        if not move.any():
            break
        s = np.where(move, s - lane.length, s)
        k = np.where(move, step + 1, k)
    out = np.empty((s.size, 2))
    for step, lane in enumerate(lanes):
        m = k == step
        if m.any():
            out[m] = positions(lane, s[m], lateral)
    return out


def _route_table(network: Any, route: list[Any]) -> tuple[np.ndarray, ...] | None:
    """The route's lanes as columns for the kernels (cached on the network by route): kind
    (0 straight, 1 sine, 2 circular), length, origin, direction, lateral direction, amplitude,
    trigonometric argument's a, b, c (see ``_compiled.route_args``), circular direction and
    radius. None where a lane is of another kind."""
    cache = network.__dict__.setdefault("_route_tables", {})
    key = tuple(route)
    if key in cache:
        return cache[key]
    lanes = [network.get_lane(index) for index in route]
    rows = []
    for lane in lanes:
        kind = type(lane)
        if kind is StraightLane or kind is SineLane:
            sine = kind is SineLane
            sl: Any = lane
            rows.append(
                (1 if sine else 0, lane.length, *sl.start, *sl.direction, *sl.direction_lateral,
                 sl.amplitude if sine else 0.0, sl.pulsation if sine else 0.0, 1.0,
                 sl.phase if sine else 0.0, 0.0, 1.0)
            )  # fmt: skip
        elif kind is CircularLane:
            c: Any = lane
            rows.append(
                (2, lane.length, *c.center, 0.0, 0.0, 0.0, 0.0, 0.0, c.direction, c.radius,
                 c.start_phase, c.direction, c.radius)
            )  # fmt: skip
        else:
            cache[key] = None
            return None
    a = np.array(rows, dtype=np.float64)
    table = (
        np.ascontiguousarray(a[:, 0].astype(np.int64)),
        np.ascontiguousarray(a[:, 1]),
        np.ascontiguousarray(a[:, 2:4]),
        np.ascontiguousarray(a[:, 4:6]),
        np.ascontiguousarray(a[:, 6:8]),
        np.ascontiguousarray(a[:, 8]),
        np.ascontiguousarray(a[:, 9]),
        np.ascontiguousarray(a[:, 10]),
        np.ascontiguousarray(a[:, 11]),
        np.ascontiguousarray(a[:, 12]),
        np.ascontiguousarray(a[:, 13]),
    )
    cache[key] = table
    return table


def _route_positions(
    k: Any, table: tuple[np.ndarray, ...], longitudinal: np.ndarray, lateral: float
) -> np.ndarray:
    kind, length, origin, dirv, lat, amp, a, b, c, cdir, radius = table
    s = np.array(longitudinal, dtype=np.float64).ravel()
    lane = np.empty(s.shape, dtype=np.int64)
    k.route_walk(s, length, lane)
    arg = np.empty(s.shape)
    if kind.any():  # a sine or circular lane: its trigonometric values, numpy's
        k.route_args(s, lane, kind, a, b, c, arg)
        cos_arg, sin_arg = np.cos(arg), np.sin(arg)
    else:  # straight lanes only: no trigonometry (route_points reads none)
        cos_arg = sin_arg = arg
    out = np.empty((s.size, 2))
    k.route_points(
        s, lane, kind, origin, dirv, lat, amp, cdir, radius, cos_arg, sin_arg,
        float(lateral), out,
    )  # fmt: skip
    return out
