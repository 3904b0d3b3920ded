"""Models that cross a process boundary: the Scene every service exchanges, and Advice.

Everything here is JSON-serializable. "No conflict" (an infinite TTCP) is encoded as ``null``,
since JSON has no infinity.
"""

from __future__ import annotations

import math
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

SCHEMA_VERSION = 1

ActionName = Literal["slow_down", "cruise", "speed_up", "turn_left", "turn_right"]
#: The paper's five high-level maneuvers, in a fixed order used for probability vectors.
ACTIONS: tuple[ActionName, ...] = ("slow_down", "cruise", "speed_up", "turn_left", "turn_right")

ScenarioName = Literal["intersection", "merge", "highway"]
SCENARIOS: tuple[ScenarioName, ...] = ("intersection", "merge", "highway")

DangerLevel = Literal["none", "low", "medium", "high", "critical"]
ConflictKind = Literal["crossing", "following", "behind"]
AdviceSource = Literal["rule", "llm", "cache", "fallback"]


class _Model(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")


class Conflict(_Model):
    """Where the paths of the ego vehicle and another vehicle meet, and when each gets there."""

    kind: ConflictKind = Field(
        description="crossing: paths meet ahead of both; following: the other vehicle is on the "
        "ego path ahead; behind: the ego vehicle is on the other vehicle's path ahead of it"
    )
    x: float = Field(description="conflict point, world frame [m]")
    y: float = Field(description="conflict point, world frame [m]")
    ego_distance: float = Field(description="path distance of the ego vehicle to the point [m]")
    other_distance: float = Field(description="path distance of the other vehicle to the point [m]")
    ttcp_ego: float | None = Field(description="ego time to the conflict point [s]; null: never")
    ttcp_other: float | None = Field(
        description="other's time to the conflict point [s]; null: never"
    )
    ttcp: float | None = Field(
        description="time until the conflict can materialize [s] (tau); null: no conflict"
    )
    delta_ttcp: float | None = Field(
        description="TTCP_other - TTCP_ego [s]: > 0 the ego vehicle gets there first"
    )
    danger: DangerLevel


class EgoState(_Model):
    lane: str = Field(description="lane index as 'from>to:id'")
    lane_id: int
    x: float
    y: float
    vx: float
    vy: float
    speed: float = Field(description="[m/s]")
    heading: float = Field(description="[rad]")
    acceleration: float = Field(description="[m/s^2], last commanded")
    target_speed: float = Field(description="speed set-point of the cruise controller [m/s]")
    target_speeds: list[float] = Field(description="set-points reachable by speed_up/slow_down")
    route: list[str] = Field(description="planned lanes, 'from>to:id' ('*' = any lane)")
    distance_to_goal: float | None = Field(description="path distance to the scenario goal [m]")
    distance_to_junction: float | None = Field(
        default=None,
        description="intersection: path distance to the stop line (<= 0: inside the junction)",
    )
    distance_to_lane_end: float | None = Field(
        default=None, description="merge: distance to the end of the acceleration lane [m]"
    )
    on_main_road: bool = Field(description="merge: left the acceleration lane; else True")
    crashed: bool


class VehicleState(_Model):
    id: int = Field(description="index in the road's vehicle list at this instant")
    lane: str
    lane_id: int
    x: float
    y: float
    rel_x: float = Field(description="longitudinal offset in the ego frame [m] (+ ahead)")
    rel_y: float = Field(description="lateral offset in the ego frame [m] (+ left)")
    vx: float
    vy: float
    speed: float
    heading: float
    length: float
    profile: str = Field(description="driver profile: conservative, standard, aggressive, abnormal")
    destination: str | None = Field(description="last node of its route, if it has one")
    conflict: Conflict | None = Field(description="the first conflict with the ego path, if any")


class LaneGap(_Model):
    relation: Literal["current", "left", "right"]
    lane: str
    lane_id: int
    gap_ahead: float | None = Field(
        description="bumper-to-bumper gap to the leader [m]; null: free"
    )
    speed_ahead: float | None
    gap_behind: float | None = Field(description="gap to the follower [m]; null: free")
    speed_behind: float | None


class ConflictZone(_Model):
    vehicle_id: int
    x: float
    y: float
    danger: DangerLevel


class RoadGeometry(_Model):
    description: str
    lanes_count: int = Field(description="lanes on the ego vehicle's road segment")
    speed_limit: float
    goal: str
    conflict_zones: list[ConflictZone]


class Scene(_Model):
    """A JSON snapshot of one decision step: the unit every service exchanges."""

    schema_version: int = SCHEMA_VERSION
    scenario: ScenarioName
    time: float = Field(description="simulated time since reset [s]")
    ego: EgoState
    vehicles: list[VehicleState]
    gaps: list[LaneGap]
    available_actions: list[ActionName]
    geometry: RoadGeometry
    tau_min: float | None = Field(description="min TTCP over all vehicles [s]; null: no conflict")

    @field_validator("available_actions")
    @classmethod
    def _non_empty(cls, v: list[ActionName]) -> list[ActionName]:
        if not v:
            raise ValueError("a scene has at least one available action")
        return v


class Advice(_Model):
    """A teacher's decision for one scene."""

    schema_version: int = SCHEMA_VERSION
    action: ActionName
    probabilities: dict[ActionName, float] = Field(
        description="probability per action; unavailable actions have 0"
    )
    reasoning: str
    source: AdviceSource
    latency_ms: float = Field(ge=0.0)
    prompt_version: str | None = None
    detail: str | None = Field(default=None, description="why a fallback happened, if it did")

    @field_validator("probabilities")
    @classmethod
    def _is_distribution(cls, v: dict[ActionName, float]) -> dict[ActionName, float]:
        total = sum(v.values())
        if any(p < 0 or not math.isfinite(p) for p in v.values()) or abs(total - 1.0) > 1e-3:
            raise ValueError(f"probabilities must be finite, >= 0 and sum to 1 (sum={total:.4f})")
        return v

    def probability_vector(self) -> list[float]:
        """Probabilities in the order of ``ACTIONS``."""
        return [float(self.probabilities.get(a, 0.0)) for a in ACTIONS]
