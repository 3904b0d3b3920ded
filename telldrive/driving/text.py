"""The one place that turns a Scene into text for prompts (deterministic: same scene, same text)."""

from __future__ import annotations

import math

from telldrive.schemas import ConflictZone, EgoState, LaneGap, Scene, VehicleState


def time_or_never(x: float | None) -> str:
    return "never" if x is None else f"{x:.1f} s"


def gap_or_free(x: float | None) -> str:
    return "free" if x is None else f"{x:.1f} m"


def scene_heading(scene: Scene) -> str:
    return f"Scenario: {scene.scenario} (t = {scene.time:.1f} s)."


def describe_gap(g: LaneGap) -> str:
    ahead = gap_or_free(g.gap_ahead) + (
        f" (leader {g.speed_ahead:.1f} m/s)" if g.speed_ahead is not None else ""
    )
    behind = gap_or_free(g.gap_behind) + (
        f" (follower {g.speed_behind:.1f} m/s)" if g.speed_behind is not None else ""
    )
    return f"- {g.relation} lane {g.lane}: ahead {ahead}, behind {behind}"


def describe_zones(zones: list[ConflictZone]) -> str:
    return "; ".join(
        f"({z.x:.1f}, {z.y:.1f}) with vehicle {z.vehicle_id} [{z.danger}]" for z in zones
    )


def describe_vehicle(v: VehicleState) -> str:
    side = "ahead" if v.rel_x >= 0 else "behind"
    lat = "left" if v.rel_y > 0.5 else "right" if v.rel_y < -0.5 else "in line"
    line = (
        f"- Vehicle {v.id} ({v.profile} driver) on lane {v.lane}: {abs(v.rel_x):.1f} m {side}, "
        f"{abs(v.rel_y):.1f} m {lat}, speed {v.speed:.1f} m/s"
    )
    if v.destination:
        line += f", heading to {v.destination}"
    c = v.conflict
    if c is None:
        return line + "; no conflict with the ego path."
    if c.kind == "following":
        what = f"it is on the ego path ahead, gap {c.ego_distance:.1f} m"
    elif c.kind == "behind":
        what = f"the ego vehicle is on its path ahead, gap {c.other_distance:.1f} m"
    else:
        what = (
            f"paths cross at ({c.x:.1f}, {c.y:.1f}); ego is {c.ego_distance:.1f} m from it, "
            f"this vehicle {c.other_distance:.1f} m"
        )
    delta = "n/a" if c.delta_ttcp is None else f"{c.delta_ttcp:+.1f} s"
    return (
        f"{line}; {what}. TTCP ego {time_or_never(c.ttcp_ego)}, "
        f"other {time_or_never(c.ttcp_other)}, time to conflict {time_or_never(c.ttcp)}, "
        f"delta TTCP {delta}, danger {c.danger.upper()}."
    )


def describe_ego(e: EgoState) -> str:
    parts = [
        f"Ego vehicle: lane {e.lane}",
        f"position ({e.x:.1f}, {e.y:.1f})",
        f"speed {e.speed:.1f} m/s",
        f"heading {math.degrees(e.heading):.0f} deg",
        f"cruise set-point {e.target_speed:.1f} m/s",
    ]
    if e.distance_to_goal is not None:
        parts.append(f"distance to goal {e.distance_to_goal:.1f} m")
    return ", ".join(parts) + "."


def describe_scene(scene: Scene) -> str:
    lines = [
        scene_heading(scene),
        f"Road: {scene.geometry.description}",
        f"Goal: {scene.geometry.goal}.",
        describe_ego(scene.ego),
        "Lane gaps:",
    ]
    lines.extend(describe_gap(g) for g in scene.gaps)
    lines.append(f"Surrounding vehicles ({len(scene.vehicles)}):")
    lines.extend(describe_vehicle(v) for v in scene.vehicles)
    if not scene.vehicles:
        lines.append("- none")
    if scene.geometry.conflict_zones:
        lines.append("Conflict zones: " + describe_zones(scene.geometry.conflict_zones))
    lines.append(f"Minimum TTCP: {time_or_never(scene.tau_min)}.")
    lines.append("Available actions: " + ", ".join(scene.available_actions) + ".")
    return "\n".join(lines)
