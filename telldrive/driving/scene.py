"""The one place that builds a Scene from a live env, and its feature vector z_t.

Conflicts come from the vehicles' planned routes: each vehicle's path is sampled along the lanes
of its route, and the first place where the ego path and another vehicle's path come closer than
``CONFLICT_WIDTH`` is their conflict point. TTCP to that point follows ``telldrive.driving.risk``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from highway_env.vehicle.controller import ControlledVehicle, MDPVehicle

from telldrive.driving import risk
from telldrive.driving.actions import available_action_names
from telldrive.driving.fast import geometry, kernel
from telldrive.driving.fast.vehicles import clip as _clip
from telldrive.schemas import (
    Conflict,
    ConflictZone,
    EgoState,
    LaneGap,
    RoadGeometry,
    Scene,
    VehicleState,
)

#: Two paths closer than this are in conflict [m] (a car width plus a margin; lanes are 4 m apart).
CONFLICT_WIDTH = 3.0
PATH_STEP = 1.5  # [m]
PATH_HORIZON_S = 6.0  # [s] of travel at the current speed (at least MIN_PATH m)
MIN_PATH = 25.0  # [m]
MAX_PATH = 150.0  # [m]
#: Vehicles farther than this from the ego vehicle are left out of the scene [m].
SCENE_RADIUS = 120.0
#: Number of vehicles in the feature vector z_t.
Z_VEHICLES = 5
FEATURE_DIM = 4 + 5 * Z_VEHICLES

RAMP_END_X = 310.0  # [m] end of the merge scenario's acceleration lane (stock MergeEnv road)
MAIN_ROADS = {("a", "b"), ("b", "c"), ("c", "d")}


def lane_name(index: tuple[str, str, int | None]) -> str:
    _from, _to, _id = index
    return f"{_from}>{_to}:{'*' if _id is None else _id}"


def _route_from_here(vehicle: Any) -> list[tuple[str, str, int | None]]:
    lane_index = vehicle.target_lane_index if isinstance(vehicle, ControlledVehicle) else None
    lane_index = lane_index or vehicle.lane_index
    route = list(getattr(vehicle, "route", None) or [])
    while route and route[0][:2] != lane_index[:2] and len(route) > 1:
        # drop lanes already left behind
        if any(r[:2] == lane_index[:2] for r in route):
            route.pop(0)
        else:
            break
    if route and route[0][:2] == lane_index[:2]:
        route[0] = lane_index
    else:
        route.insert(0, lane_index)
    return route


def _resolve_lanes(route: list[Any], network: Any) -> list[tuple[str, str, int]]:
    """Give every route entry a lane id that exists (keep the lane, else the nearest one)."""
    out = []
    current = int(route[0][2] or 0)
    for _from, _to, _id in route:
        n = len(network.graph[_from][_to])
        lane_id = int(_clip(current if _id is None else _id, 0, n - 1))
        out.append((_from, _to, lane_id))
        current = lane_id
    return out


def sample_path(vehicle: Any, network: Any) -> tuple[np.ndarray, np.ndarray]:
    """Points along the vehicle's planned route, from its position on, and their arc lengths."""
    route = _resolve_lanes(_route_from_here(vehicle), network)
    lane = network.get_lane(route[0])
    s0 = float(lane.local_coordinates(vehicle.position)[0])
    length = float(_clip(vehicle.speed * PATH_HORIZON_S, MIN_PATH, MAX_PATH))
    arcs = np.arange(0.0, length + 1e-9, PATH_STEP)
    # network.position_heading_along_route at every s0 + arc, vectorized (same values)
    points = geometry.positions_along_route(network, route, s0 + arcs)
    # The first point is the vehicle itself, not its projection on the lane centre.
    points[0] = vehicle.position
    return points, arcs


def _accel(vehicle: Any) -> float:
    a = float(getattr(vehicle, "action", {}).get("acceleration", 0.0))
    return float(_clip(a, -3.0, 3.0))


def _v_max(vehicle: Any) -> float:
    limit = getattr(vehicle.lane, "speed_limit", None)
    target = getattr(vehicle, "target_speed", None)
    cands = [x for x in (limit, target) if x is not None]
    return float(max(cands)) if cands else risk.INF


def _apart(a: np.ndarray, b: np.ndarray) -> bool:
    """Whether every point of a is at least CONFLICT_WIDTH from every point of b, judged from
    their bounding boxes with a margin (then no pair is close and ``find_conflict`` finds
    nothing; the distances need not be computed)."""
    lo_a, hi_a = a.min(axis=0), a.max(axis=0)
    lo_b, hi_b = b.min(axis=0), b.max(axis=0)
    gap = np.maximum(lo_b - hi_a, lo_a - hi_b)
    return bool((gap > CONFLICT_WIDTH + 1e-6).any())


def find_conflict(
    ego: Any,
    other: Any,
    ego_path: tuple[np.ndarray, np.ndarray],
    other_path: tuple[np.ndarray, np.ndarray],
) -> Conflict | None:
    e_pts, e_s = ego_path
    o_pts, o_s = other_path
    if kernel.enabled():  # the same search compiled: the first close pair, then the argmin
        i, j, k = kernel.kernels().first_conflict(e_pts, o_pts, CONFLICT_WIDTH)
        if i < 0:
            return None
    else:
        if _apart(e_pts, o_pts):
            return None
        # np.linalg.norm(e_pts[:, None] - o_pts[None], axis=-1), the same operations
        dx = e_pts[:, 0][:, None] - o_pts[:, 0][None, :]
        dy = e_pts[:, 1][:, None] - o_pts[:, 1][None, :]
        d = np.sqrt(dx * dx + dy * dy)
        close = d < CONFLICT_WIDTH
        if not close.any():
            return None
        ego_rows = np.flatnonzero(close.any(axis=1))
        i = int(ego_rows[0])
        j = int(np.flatnonzero(close[i])[0])
        if i > 0 and j == 0:
            k = int(np.argmin(d[:, 0]))
        elif i == 0 and j > 0:
            k = int(np.argmin(d[0, :]))
    length = 0.5 * (ego.LENGTH + other.LENGTH)
    if i > 0 and j == 0:
        kind = "following"
        ego_distance, other_distance = float(e_s[k]) - length, 0.0
        x, y = float(other.position[0]), float(other.position[1])
    elif i == 0 and j > 0:
        kind = "behind"
        ego_distance, other_distance = 0.0, float(o_s[k]) - length
        x, y = float(ego.position[0]), float(ego.position[1])
    else:
        kind = "crossing"
        ego_distance, other_distance = float(e_s[i]), float(o_s[j])
        x, y = (e_pts[i] + o_pts[j]) / 2.0
        x, y = float(x), float(y)
    timing = risk.conflict_timing(
        kind,  # type: ignore[arg-type]
        ego_distance,
        other_distance,
        float(ego.speed),
        float(other.speed),
        _accel(ego),
        _accel(other),
        _v_max(ego),
        _v_max(other),
    )
    return Conflict(
        kind=timing.kind,
        x=x,
        y=y,
        ego_distance=ego_distance,
        other_distance=other_distance,
        ttcp_ego=_finite(timing.ttcp_ego),
        ttcp_other=_finite(timing.ttcp_other),
        ttcp=_finite(timing.tau),
        delta_ttcp=_finite(timing.delta_ttcp),
        danger=risk.danger_level(timing.tau, timing.delta_ttcp, timing.kind),
    )


def _finite(x: float) -> float | None:
    return None if math.isinf(x) or math.isnan(x) else float(x)


def _x_aligned_gaps(env: Any, ego: Any, vehicles: list[Any]) -> list[LaneGap]:
    """Gaps on straight, x-aligned lanes (highway, merge main road)."""
    scenario = env.scenario
    ego_id = int(ego.lane_index[2])
    if scenario == "merge":
        on_ramp = ego.lane_index[:2] in {("j", "k"), ("k", "b")} or ego_id == 2
        current_id = 2 if on_ramp else ego_id
        lanes_count = 3
    else:
        current_id = ego_id
        lanes_count = len(env.road.network.graph[ego.lane_index[0]][ego.lane_index[1]])
    gaps = []
    for relation, lane_id in (("current", current_id), ("left", current_id - 1)):
        gaps.append(_gap(relation, lane_id, env, ego, vehicles))
    if current_id + 1 < lanes_count and not (scenario == "merge" and current_id + 1 == 2):
        gaps.append(_gap("right", current_id + 1, env, ego, vehicles))
    return [g for g in gaps if 0 <= g.lane_id < lanes_count]


def _gap(relation: str, lane_id: int, env: Any, ego: Any, vehicles: list[Any]) -> LaneGap:
    ahead: tuple[float, float] | None = None
    behind: tuple[float, float] | None = None
    for v in vehicles:
        lid = int(v.target_lane_index[2]) if isinstance(v, ControlledVehicle) else v.lane_index[2]
        lid = lid if v.lane_index[:2] not in {("j", "k"), ("k", "b")} else 2
        if lid != lane_id and int(v.lane_index[2]) != lane_id:
            continue
        dx = float(v.position[0] - ego.position[0])
        gap = abs(dx) - 0.5 * (v.LENGTH + ego.LENGTH)
        if dx >= 0 and (ahead is None or gap < ahead[0]):
            ahead = (gap, float(v.speed))
        if dx < 0 and (behind is None or gap < behind[0]):
            behind = (gap, float(v.speed))
    road = ego.lane_index[:2]
    name = (
        ("ramp" if lane_id == 2 else f"main:{lane_id}")
        if env.scenario == "merge"
        else lane_name((road[0], road[1], lane_id))
    )
    return LaneGap(
        relation=relation,  # type: ignore[arg-type]
        lane=name,
        lane_id=lane_id,
        gap_ahead=None if ahead is None else ahead[0],
        speed_ahead=None if ahead is None else ahead[1],
        gap_behind=None if behind is None else behind[0],
        speed_behind=None if behind is None else behind[1],
    )


def _distance_to_goal(env: Any, ego: Any) -> float | None:
    if env.scenario == "merge":
        return float(env.config["goal_x"] - ego.position[0])
    if env.scenario == "intersection":
        route = _route_from_here(ego)
        net = env.road.network
        total = 0.0
        for k, idx in enumerate(route):
            lane = net.get_lane(idx if idx[2] is not None else (idx[0], idx[1], 0))
            start = float(lane.local_coordinates(ego.position)[0]) if k == 0 else 0.0
            if "il" in idx[0] and "o" in idx[1]:
                return max(total + 25.0 - start, 0.0)  # has_arrived: 25 m into the exit lane
            total += float(lane.length) - start
        return None
    return None


def _distance_to_junction(env: Any, ego: Any) -> float | None:
    if env.scenario != "intersection":
        return None
    _from, _to, _ = ego.lane_index
    if not (_from.startswith("o") and _to.startswith("ir")):
        return 0.0 if _from.startswith("ir") else None  # inside, or already on the exit lane
    return float(ego.lane.length - ego.lane.local_coordinates(ego.position)[0])


def _geometry(env: Any, ego: Any, zones: list[ConflictZone]) -> RoadGeometry:
    lanes = env.road.network.graph[ego.lane_index[0]][ego.lane_index[1]]
    limit = float(getattr(ego.lane, "speed_limit", 0.0) or 0.0)
    if env.scenario == "intersection":
        desc = (
            "Unsignalized four-way intersection, one lane per direction, no traffic lights. "
            "The ego vehicle approaches from the south and turns left to the west exit; it has "
            "the lowest priority: the east-west road has the right of way, and the ego vehicle "
            "must yield to crossing and oncoming traffic that reaches a conflict point first."
        )
        goal = "reach the west exit (25 m into the exit lane) without a collision"
    elif env.scenario == "merge":
        desc = (
            "High-speed on-ramp: the main road has two lanes (0 left, 1 right); the ramp joins "
            "as lane 2, an acceleration lane from x=230 m to x=310 m that ends at a barrier. "
            "The ego vehicle must match speed, pick a gap in lane 1 and merge left before x=310 m."
        )
        goal = f"be on a main-road lane past x={env.config['goal_x']:.0f} m without a collision"
    else:
        desc = (
            f"Straight highway with {len(lanes)} lanes (0 leftmost), dense traffic of mixed "
            "conservative, standard and aggressive drivers."
        )
        goal = f"drive {env.config['duration']} s without a collision, at a high speed"
    return RoadGeometry(
        description=desc,
        lanes_count=len(lanes),
        speed_limit=limit,
        goal=goal,
        conflict_zones=zones,
    )


def scene_from_env(env: Any) -> Scene:
    """A JSON-serializable snapshot of the env's current decision step.

    With the ego-state observation the env built this step's Scene for its observation
    already (``EgoStateObservation.last_scene``): that one is returned (Scenes are frozen).
    """
    base = env.unwrapped
    cached = getattr(getattr(base, "observation_type", None), "last_scene", None)
    if cached is not None and cached[0] == scene_key(base):
        return cached[1]
    return build_scene(base)


def scene_key(base: Any) -> tuple[int, float, int]:
    """Identifies a decision step: the road (new at every reset), the time and the step."""
    return (id(base.road), float(base.time), int(base.steps))


def build_scene(env: Any) -> Scene:
    """The Scene of the env's current state, always built anew."""
    base = env.unwrapped
    road, ego = base.road, base.vehicle
    net = road.network
    ego_path = sample_path(ego, net)
    c, s = math.cos(ego.heading), math.sin(ego.heading)
    # np.linalg.norm(v.position - ego.position) of every vehicle at once (the same dot kernel)
    delta = np.array([v.position for v in road.vehicles]).reshape(-1, 2) - ego.position
    near = (np.sqrt(np.vecdot(delta, delta)) < SCENE_RADIUS).tolist()
    others = [v for v, close in zip(road.vehicles, near, strict=True) if close and v is not ego]
    vehicles: list[VehicleState] = []
    zones: list[ConflictZone] = []
    for v in others:
        vid = road.vehicles.index(v)
        conflict = find_conflict(ego, v, ego_path, sample_path(v, net))
        dx, dy = v.position - ego.position
        route = getattr(v, "route", None)
        vehicles.append(
            VehicleState(
                id=vid,
                lane=lane_name(v.lane_index),
                lane_id=int(v.lane_index[2]),
                x=float(v.position[0]),
                y=float(v.position[1]),
                rel_x=float(c * dx + s * dy),
                rel_y=float(s * dx - c * dy),  # highway-env's y axis points right
                vx=float(v.velocity[0]),
                vy=float(v.velocity[1]),
                speed=float(v.speed),
                heading=float(v.heading),
                length=float(v.LENGTH),
                profile=("abnormal" if getattr(v, "abnormal", False) else "")
                or str(getattr(v, "profile", "standard")),
                destination=route[-1][1] if route else None,
                conflict=conflict,
            )
        )
        if conflict is not None and conflict.kind == "crossing" and conflict.ttcp is not None:
            zones.append(
                ConflictZone(vehicle_id=vid, x=conflict.x, y=conflict.y, danger=conflict.danger)
            )
    vehicles.sort(key=lambda v: v.rel_x**2 + v.rel_y**2)
    if base.scenario == "intersection":
        gaps = [_path_gap(ego, vehicles)]
    else:
        gaps = _x_aligned_gaps(base, ego, others)
    taus = [v.conflict.ttcp for v in vehicles if v.conflict and v.conflict.ttcp is not None]
    route = getattr(ego, "route", None) or [ego.lane_index]
    return Scene(
        scenario=base.scenario,
        time=float(base.time),
        ego=EgoState(
            lane=lane_name(ego.lane_index),
            lane_id=int(ego.lane_index[2]),
            x=float(ego.position[0]),
            y=float(ego.position[1]),
            vx=float(ego.velocity[0]),
            vy=float(ego.velocity[1]),
            speed=float(ego.speed),
            heading=float(ego.heading),
            acceleration=float(getattr(ego, "action", {}).get("acceleration", 0.0)),
            target_speed=float(getattr(ego, "target_speed", ego.speed)),
            target_speeds=[float(x) for x in getattr(ego, "target_speeds", [])]
            if isinstance(ego, MDPVehicle)
            else [],
            route=[lane_name(r) for r in route],
            distance_to_goal=_distance_to_goal(base, ego),
            distance_to_junction=_distance_to_junction(base, ego),
            distance_to_lane_end=(
                RAMP_END_X - float(ego.position[0])
                if base.scenario == "merge" and not base._on_main_road()
                else None
            ),
            on_main_road=base._on_main_road() if base.scenario == "merge" else True,
            crashed=bool(ego.crashed),
        ),
        vehicles=vehicles,
        gaps=gaps,
        available_actions=available_action_names(base),
        geometry=_geometry(base, ego, zones),
        tau_min=min(taus) if taus else None,
    )


def _path_gap(ego: Any, vehicles: list[VehicleState]) -> LaneGap:
    ahead = [v for v in vehicles if v.conflict and v.conflict.kind == "following"]
    behind = [v for v in vehicles if v.conflict and v.conflict.kind == "behind"]
    lead = min(ahead, key=lambda v: v.conflict.ego_distance) if ahead else None  # type: ignore[union-attr]
    follow = min(behind, key=lambda v: v.conflict.other_distance) if behind else None  # type: ignore[union-attr]
    return LaneGap(
        relation="current",
        lane=lane_name(ego.lane_index),
        lane_id=int(ego.lane_index[2]),
        gap_ahead=lead.conflict.ego_distance if lead and lead.conflict else None,
        speed_ahead=lead.speed if lead else None,
        gap_behind=follow.conflict.other_distance if follow and follow.conflict else None,
        speed_behind=follow.speed if follow else None,
    )


def scene_features(scene: Scene) -> np.ndarray:
    """The fixed-length memory key z_t (Algorithm 1): ego state, then the most critical vehicles.

    Layout (``FEATURE_DIM`` = 29, float32): [ego speed/30, cos h, sin h, distance to goal/200]
    then for the ``Z_VEHICLES`` vehicles with the smallest TTCP (then the nearest):
    [rel_x/100, rel_y/100, rel_vx/30, rel_vy/30, 1/(1+TTCP)] (TTCP term 0 without conflict),
    zero-padded.
    """
    e = scene.ego
    z = np.zeros(FEATURE_DIM, dtype=np.float32)
    z[0] = e.speed / 30.0
    z[1] = math.cos(e.heading)
    z[2] = math.sin(e.heading)
    z[3] = (e.distance_to_goal or 0.0) / 200.0

    def key(v: VehicleState) -> tuple[float, float]:
        t = v.conflict.ttcp if v.conflict and v.conflict.ttcp is not None else math.inf
        return (t, v.rel_x**2 + v.rel_y**2)

    for k, v in enumerate(sorted(scene.vehicles, key=key)[:Z_VEHICLES]):
        t = v.conflict.ttcp if v.conflict else None
        z[4 + 5 * k : 9 + 5 * k] = (
            v.rel_x / 100.0,
            v.rel_y / 100.0,
            (v.vx - e.vx) / 30.0,
            (v.vy - e.vy) / 30.0,
            0.0 if t is None else 1.0 / (1.0 + t),
        )
    return np.clip(z, -10.0, 10.0)
