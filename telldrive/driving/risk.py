"""Time to Conflict Point (TTCP) risk metrics.

The paper (Decision Engine) estimates, for each surrounding vehicle, the time to the point where
its path meets the ego path, by a rotation-projection: rotate the plane so that the ego heading
is the x-axis, project the other vehicle's motion onto it, and intersect. Times to the point
assume constant acceleration, capped at the speed limit (as the authors' own TTCP helper does).

Conventions (all times in seconds, ``math.inf`` = never / no conflict, never NaN):

- ``ttcp_ego``, ``ttcp_other``: time for each vehicle to reach the conflict point.
- ``delta_ttcp = ttcp_other - ttcp_ego``: positive when the ego vehicle gets there first.
- ``tau``: when the conflict can materialize. For a crossing it is ``max(ttcp_ego, ttcp_other)``
  (both must have arrived); for car following it is the time to collision with the leader
  (or with the follower, for a vehicle behind), infinite when the gap is not closing.
- ``omega(tau_min, infraction) = max(1 / tau_min, beta * 1{infraction})`` (the Reflective
  Evaluator's risk function).
"""

from __future__ import annotations

import math
from typing import NamedTuple

from telldrive.schemas import ConflictKind, DangerLevel

INF = math.inf
#: A conflict point counts as passed once a vehicle is this far beyond it [m].
PASSED_MARGIN = 3.0
#: Paths closer than this laterally are the same path [m] (half a lane plus a margin).
SAME_PATH_LATERAL = 2.5
#: Headings closer than this are parallel (no crossing point) [rad].
PARALLEL_ANGLE = math.radians(8.0)
#: Default beta for the infraction term of Omega.
DEFAULT_BETA = 10.0


class ConflictTiming(NamedTuple):
    kind: ConflictKind
    ttcp_ego: float
    ttcp_other: float
    tau: float
    delta_ttcp: float


class StraightConflict(NamedTuple):
    """A conflict found by rotation-projection of straight-line motion."""

    kind: ConflictKind
    x: float
    y: float
    ego_distance: float
    other_distance: float


def time_to_cover(distance: float, speed: float, accel: float = 0.0, v_max: float = INF) -> float:
    """Time to travel ``distance`` from ``speed`` under constant ``accel``, speed capped at v_max.

    A vehicle that stops before covering the distance never arrives (``inf``).
    """
    if distance <= 0.0:
        return 0.0
    speed = max(speed, 0.0)
    if speed >= v_max and accel > 0:
        accel = 0.0
    if abs(accel) < 1e-9:
        return distance / speed if speed > 1e-6 else INF
    if accel > 0 and math.isfinite(v_max):
        t_cap = (v_max - speed) / accel
        d_cap = speed * t_cap + 0.5 * accel * t_cap**2
        if distance > d_cap:
            return t_cap + (distance - d_cap) / v_max
    disc = speed * speed + 2.0 * accel * distance
    if disc < 0.0:  # decelerating: stops first
        return INF
    return (-speed + math.sqrt(disc)) / accel


def conflict_timing(
    kind: ConflictKind,
    ego_distance: float,
    other_distance: float,
    ego_speed: float,
    other_speed: float,
    ego_accel: float = 0.0,
    other_accel: float = 0.0,
    ego_v_max: float = INF,
    other_v_max: float = INF,
) -> ConflictTiming:
    """TTCP of both vehicles to a conflict point at the given path distances."""
    if kind == "crossing":
        if ego_distance < -PASSED_MARGIN or other_distance < -PASSED_MARGIN:
            return ConflictTiming(kind, INF, INF, INF, 0.0)
        t_e = time_to_cover(ego_distance, ego_speed, ego_accel, ego_v_max)
        t_o = time_to_cover(other_distance, other_speed, other_accel, other_v_max)
        tau = max(t_e, t_o)
        return ConflictTiming(kind, t_e, t_o, tau, _delta(t_o, t_e))
    if kind == "following":  # the other vehicle is ahead on the ego path, at the point already
        gap = max(ego_distance, 0.0)
        t_e = time_to_cover(gap, ego_speed, ego_accel, ego_v_max)
        closing = ego_speed - other_speed
        tau = gap / closing if closing > 1e-6 else INF
        return ConflictTiming(kind, t_e, 0.0, tau, _delta(0.0, t_e))
    # behind: the ego vehicle is ahead on the other's path
    gap = max(other_distance, 0.0)
    t_o = time_to_cover(gap, other_speed, other_accel, other_v_max)
    closing = other_speed - ego_speed
    tau = gap / closing if closing > 1e-6 else INF
    return ConflictTiming(kind, 0.0, t_o, tau, _delta(t_o, 0.0))


def _delta(t_other: float, t_ego: float) -> float:
    if math.isinf(t_other) and math.isinf(t_ego):
        return 0.0
    return t_other - t_ego  # +inf / -inf are meaningful: one side never arrives


def straight_conflict(
    ego_xy: tuple[float, float],
    ego_heading: float,
    other_xy: tuple[float, float],
    other_heading: float,
    vehicle_length: float = 5.0,
) -> StraightConflict | None:
    """Rotation-projection: where the straight-line paths of two vehicles meet, if anywhere.

    The other vehicle is expressed in the ego frame (ego heading = +x). Its path is the line
    through its position along its heading; the conflict point is where that line crosses the
    ego x-axis. Parallel paths either share a lane (car following, ahead or behind) or never meet.
    """
    c, s = math.cos(ego_heading), math.sin(ego_heading)
    dx, dy = other_xy[0] - ego_xy[0], other_xy[1] - ego_xy[1]
    px, py = c * dx + s * dy, -s * dx + c * dy  # rotate the world by -ego_heading
    phi = _wrap(other_heading - ego_heading)
    sin_phi, cos_phi = math.sin(phi), math.cos(phi)
    if abs(sin_phi) < math.sin(PARALLEL_ANGLE):
        if abs(py) > SAME_PATH_LATERAL:
            return None  # parallel lanes never meet
        if cos_phi < 0:
            return None  # opposite direction on a shared line: handled as head-on is not modelled
        gap = abs(px) - vehicle_length
        if px >= 0:
            return StraightConflict("following", other_xy[0], other_xy[1], gap, 0.0)
        return StraightConflict("behind", ego_xy[0], ego_xy[1], 0.0, gap)
    other_distance = -py / sin_phi  # along the other's heading to the ego x-axis
    ego_distance = px + other_distance * cos_phi
    x = ego_xy[0] + c * ego_distance
    y = ego_xy[1] + s * ego_distance
    return StraightConflict("crossing", x, y, ego_distance, other_distance)


def ttcp_straight(
    ego_xy: tuple[float, float],
    ego_heading: float,
    ego_speed: float,
    other_xy: tuple[float, float],
    other_heading: float,
    other_speed: float,
    ego_accel: float = 0.0,
    other_accel: float = 0.0,
) -> ConflictTiming | None:
    """TTCP by rotation-projection of straight-line motion; None when the paths never meet."""
    conflict = straight_conflict(ego_xy, ego_heading, other_xy, other_heading)
    if conflict is None:
        return None
    return conflict_timing(
        conflict.kind,
        conflict.ego_distance,
        conflict.other_distance,
        ego_speed,
        other_speed,
        ego_accel,
        other_accel,
    )


def danger_level(tau: float, delta_ttcp: float, kind: ConflictKind = "crossing") -> DangerLevel:
    """Danger from the time to conflict and the arrival margin (thresholds about 1, 3 and 5 s)."""
    if math.isinf(tau):
        return "none"
    if kind != "crossing":  # car following: time to collision alone
        if tau < 2.0:
            return "critical"
        if tau < 4.0:
            return "high"
        if tau < 8.0:
            return "medium"
        return "low"
    margin = abs(delta_ttcp)
    if tau < 2.0 or (margin < 1.0 and tau < 5.0):
        return "critical"
    if margin < 3.0 and tau < 8.0:
        return "high"
    if margin < 5.0:
        return "medium"
    return "low"


def tau_min(taus: list[float]) -> float:
    return min(taus, default=INF)


def omega(tau: float, infraction: bool, beta: float = DEFAULT_BETA) -> float:
    """Omega(s, a) = max(1 / tau, beta * 1{infraction}); 0 when there is no conflict at all."""
    # A conflict now (tau = 0) is capped at 1 / 1 ms so that Omega stays finite.
    inv = 0.0 if math.isinf(tau) else 1.0 / max(tau, 1e-3)
    return max(inv, beta if infraction else 0.0)


def _wrap(angle: float) -> float:
    return (angle + math.pi) % (2 * math.pi) - math.pi
