"""Models that cross a process boundary: the Scene every service exchanges, and Advice.

Everything here is JSON-serializable. "No conflict" (an infinite TTCP) is encoded as ``null``,
since JSON has no infinity.
"""

from __future__ import annotations

import math
from datetime import datetime
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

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


#: The largest magnitude of a Scene's positions [m], speeds [m/s], lengths, distances and
#: headings: far above any driving scene, and low enough that the teachers' predictions (speeds
#: squared, say) stay finite. Declared in the JSON schema (minimum, maximum) for clients.
SCENE_NUMBER_LIMIT = 1e6
#: A finite number (JSON has no NaN or infinity; "no conflict" is null).
Finite = Annotated[float, Field(allow_inf_nan=False)]
#: A finite number within ±SCENE_NUMBER_LIMIT. Times (TTCP) are only Finite: a slow approach
#: takes arbitrarily long.
Bounded = Annotated[
    float, Field(allow_inf_nan=False, ge=-SCENE_NUMBER_LIMIT, le=SCENE_NUMBER_LIMIT)
]


class Conflict(_Model):
    """Where the paths of the ego vehicle and another vehicle meet, and when each gets there."""

    kind: ConflictKind = Field(
        description="crossing: paths meet ahead of both; following: the other vehicle is on the "
        "ego path ahead; behind: the ego vehicle is on the other vehicle's path ahead of it"
    )
    x: Bounded = Field(description="conflict point, world frame [m]")
    y: Bounded = Field(description="conflict point, world frame [m]")
    ego_distance: Bounded = Field(description="path distance of the ego vehicle to the point [m]")
    other_distance: Bounded = Field(
        description="path distance of the other vehicle to the point [m]"
    )
    ttcp_ego: Finite | None = Field(description="ego time to the conflict point [s]; null: never")
    ttcp_other: Finite | None = Field(
        description="other's time to the conflict point [s]; null: never"
    )
    ttcp: Finite | None = Field(
        description="time until the conflict can materialize [s] (tau); null: no conflict"
    )
    delta_ttcp: Finite | None = Field(
        description="TTCP_other - TTCP_ego [s]: > 0 the ego vehicle gets there first"
    )
    danger: DangerLevel


class EgoState(_Model):
    lane: str = Field(description="lane index as 'from>to:id'")
    lane_id: int
    x: Bounded
    y: Bounded
    vx: Bounded
    vy: Bounded
    speed: Bounded = Field(description="[m/s]")
    heading: Bounded = Field(description="[rad]")
    acceleration: Bounded = Field(description="[m/s^2], last commanded")
    target_speed: Bounded = Field(description="speed set-point of the cruise controller [m/s]")
    target_speeds: list[Bounded] = Field(description="set-points reachable by speed_up/slow_down")
    route: list[str] = Field(description="planned lanes, 'from>to:id' ('*' = any lane)")
    distance_to_goal: Bounded | None = Field(description="path distance to the scenario goal [m]")
    distance_to_junction: Bounded | None = Field(
        default=None,
        description="intersection: path distance to the stop line (<= 0: inside the junction)",
    )
    distance_to_lane_end: Bounded | None = Field(
        default=None, description="merge: distance to the end of the acceleration lane [m]"
    )
    on_main_road: bool = Field(description="merge: left the acceleration lane; else True")
    crashed: bool


class VehicleState(_Model):
    id: int = Field(description="index in the road's vehicle list at this instant")
    lane: str
    lane_id: int
    x: Bounded
    y: Bounded
    rel_x: Bounded = Field(description="longitudinal offset in the ego frame [m] (+ ahead)")
    rel_y: Bounded = Field(description="lateral offset in the ego frame [m] (+ left)")
    vx: Bounded
    vy: Bounded
    speed: Bounded
    heading: Bounded
    length: Bounded
    profile: str = Field(description="driver profile: conservative, standard, aggressive, abnormal")
    destination: str | None = Field(description="last node of its route, if it has one")
    conflict: Conflict | None = Field(description="the first conflict with the ego path, if any")


class LaneGap(_Model):
    relation: Literal["current", "left", "right"]
    lane: str
    lane_id: int
    gap_ahead: Bounded | None = Field(
        description="bumper-to-bumper gap to the leader [m]; null: free"
    )
    speed_ahead: Bounded | None
    gap_behind: Bounded | None = Field(description="gap to the follower [m]; null: free")
    speed_behind: Bounded | None


class ConflictZone(_Model):
    vehicle_id: int
    x: Bounded
    y: Bounded
    danger: DangerLevel


class RoadGeometry(_Model):
    description: str
    lanes_count: int = Field(description="lanes on the ego vehicle's road segment")
    speed_limit: Bounded
    goal: str
    conflict_zones: list[ConflictZone]


class Scene(_Model):
    """A JSON snapshot of one decision step: the unit every service exchanges."""

    schema_version: int = SCHEMA_VERSION
    scenario: ScenarioName
    time: Bounded = Field(description="simulated time since reset [s]")
    ego: EgoState
    vehicles: list[VehicleState]
    gaps: list[LaneGap]
    available_actions: list[ActionName] = Field(json_schema_extra={"minItems": 1})
    geometry: RoadGeometry
    tau_min: Finite | None = Field(description="min TTCP over all vehicles [s]; null: no conflict")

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


# --- Memory Repository (services/memory) -------------------------------------------------------

MemorySource = Literal["seed", "episode", "reflection", "human"]
LessonKind = Literal["constraint", "prompt", "policy"]
MemoryWriteStatus = Literal["created", "updated", "evicted"]
#: A float that JSON NaN / Infinity (or an overflowing 1e999) never passes.
FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]
MAX_MEMORY_TEXT = 20_000  # [characters] per text field
MAX_MEMORY_DIM = 1024  # longest accepted feature vector; the service checks the exact length
MAX_MEMORY_BATCH = 1000  # records per POST /memories
MAX_SEARCH_K = 100
#: Ids, seeds and episodes are SQLite INTEGERs (int64).
Int64 = Annotated[int, Field(ge=-(2**63), le=2**63 - 1)]

_Z_EXAMPLE: list[Any] = [0.33, 1.0, 0.0, 0.5] + [0.0] * 25


class MemoryCreate(_Model):
    """One experience for the Memory Repository: the scene key z, what was done, what followed.

    Give ``z`` (the feature vector, ``scene_features``) or ``scene`` (the service derives z and
    the text from it), and ``scene_text`` unless ``scene`` is given.
    """

    model_config = ConfigDict(
        frozen=True,
        extra="forbid",
        json_schema_extra={
            "examples": [
                {
                    "scenario": "intersection",
                    "z": _Z_EXAMPLE,
                    "scene_text": "Ego at 10 m/s, 20 m before the junction; a car crosses in 3 s.",
                    "action": "slow_down",
                    "reasoning": "Crossing car reaches the conflict point first: yield.",
                    "reward": 0.4,
                    "crashed": False,
                    "omega": 0.33,
                    "source": "episode",
                    "seed": 7,
                    "episode": 12,
                }
            ]
        },
    )

    scenario: ScenarioName
    z: list[FiniteFloat] | None = Field(
        default=None,
        min_length=1,
        max_length=MAX_MEMORY_DIM,
        description="scene feature vector z_t",
    )
    scene: Scene | None = Field(
        default=None, description="the scene itself, instead of z / scene_text"
    )
    scene_text: str | None = Field(default=None, max_length=MAX_MEMORY_TEXT)
    action: ActionName
    reasoning: str = Field(default="", max_length=MAX_MEMORY_TEXT)
    reward: FiniteFloat = Field(default=0.0, description="reward that followed the action")
    crashed: bool = Field(default=False, description="the action ended in a crash")
    omega: FiniteFloat = Field(default=0.0, ge=0.0, description="risk Omega(s, a) of the step")
    source: MemorySource = "episode"
    seed: Int64 | None = Field(default=None, description="env seed of the episode")
    episode: Int64 | None = Field(
        default=None, ge=0, description="episode that produced the record"
    )

    @model_validator(mode="after")
    def _key_and_text(self) -> MemoryCreate:
        if self.z is None and self.scene is None:
            raise ValueError("give z (the scene feature vector) or scene")
        if self.scene_text is None and self.scene is None:
            raise ValueError("give scene_text or scene")
        if self.scene is not None and self.scene.scenario != self.scenario:
            raise ValueError(
                f"scene.scenario is {self.scene.scenario!r} but scenario is {self.scenario!r}"
            )
        return self


class MemoryPublic(_Model):
    id: int
    scenario: ScenarioName
    z: list[float]
    scene_text: str
    action: ActionName
    reasoning: str
    reward: float
    crashed: bool
    omega: float
    source: MemorySource
    seed: int | None
    episode: int | None
    created_at: datetime
    updated_at: datetime = Field(description="last near-duplicate update (else created_at)")
    last_hit_at: datetime | None = Field(description="last time a search returned it")
    hit_count: int = Field(description="times a search returned it")


class MemoryWriteResult(_Model):
    id: int = Field(description="the record written (for 'updated': the existing record)")
    status: MemoryWriteStatus = Field(
        description="created; updated: a near-duplicate (same action, similarity >= threshold) "
        "was updated instead; evicted: created, then evicted at once by the capacity limit"
    )
    similarity: float | None = Field(
        default=None, description="for 'updated': similarity to the record"
    )


class MemoryWriteResponse(_Model):
    results: list[MemoryWriteResult] = Field(description="one per input record, in order")
    evicted: list[int] = Field(description="ids removed by the capacity limit")


class MemoryPage(_Model):
    items: list[MemoryPublic]
    total: int
    limit: int
    offset: int


class SearchRequest(_Model):
    """Search by a feature vector z (with its scenario) or by a Scene."""

    model_config = ConfigDict(
        frozen=True,
        extra="forbid",
        json_schema_extra={
            "examples": [{"scenario": "intersection", "z": _Z_EXAMPLE, "k": 3}],
        },
    )

    scenario: ScenarioName | None = Field(
        default=None, description="required with z; default: scene's"
    )
    z: list[FiniteFloat] | None = Field(default=None, min_length=1, max_length=MAX_MEMORY_DIM)
    scene: Scene | None = None
    k: int = Field(default=3, ge=1, le=MAX_SEARCH_K, description="how many records at most")
    min_similarity: FiniteFloat | None = Field(default=None, ge=-1.0, le=1.0)

    @model_validator(mode="after")
    def _one_key(self) -> SearchRequest:
        if (self.z is None) == (self.scene is None):
            raise ValueError("give exactly one of z and scene")
        if self.z is not None and self.scenario is None:
            raise ValueError("scenario is required with z")
        if self.scene is not None and self.scenario not in (None, self.scene.scenario):
            raise ValueError(
                f"scene.scenario is {self.scene.scenario!r} but scenario is {self.scenario!r}"
            )
        return self

    @property
    def target_scenario(self) -> ScenarioName:
        if self.scenario is not None:
            return self.scenario
        assert self.scene is not None  # the validator guarantees it
        return self.scene.scenario


class SearchHit(_Model):
    similarity: float = Field(description="cosine similarity to the query, in [-1, 1]")
    memory: MemoryPublic


class SearchResponse(_Model):
    scenario: ScenarioName
    k: int
    hits: list[SearchHit] = Field(description="most similar first; empty for an empty store")


class LessonCreate(_Model):
    """A reflection lesson (Delta Constraint / Delta Prompt / Delta Policy) for one scenario."""

    model_config = ConfigDict(
        frozen=True,
        extra="forbid",
        json_schema_extra={
            "examples": [
                {
                    "scenario": "intersection",
                    "kind": "constraint",
                    "text": "Never enter the junction while a crossing car's TTCP is under 2 s.",
                    "episode": 12,
                }
            ]
        },
    )

    scenario: ScenarioName
    kind: LessonKind
    text: str = Field(min_length=1, max_length=MAX_MEMORY_TEXT)
    episode: Int64 | None = Field(
        default=None, ge=0, description="the episode whose reflection produced it"
    )
    active: bool = True


class LessonUpdate(_Model):
    model_config = ConfigDict(
        frozen=True, extra="forbid", json_schema_extra={"examples": [{"active": False}]}
    )

    kind: LessonKind | None = None
    text: str | None = Field(default=None, min_length=1, max_length=MAX_MEMORY_TEXT)
    active: bool | None = None


class LessonPublic(_Model):
    id: int
    scenario: ScenarioName
    kind: LessonKind
    text: str
    episode: int | None
    active: bool
    created_at: datetime
    updated_at: datetime


# --- Teacher (services/teacher) ----------------------------------------------------------------

MAX_ADVISE_BATCH = 1024  # scenes per POST /advise
MAX_EPISODE_STEPS = 2000  # steps per POST /reflect


class AdviseRequest(_Model):
    """One scene or a batch: ``{"scene": ...}`` or ``{"scenes": [...]}``."""

    # what _one_of enforces, declared for clients and OpenAPI fuzzers
    model_config = ConfigDict(
        frozen=True,
        extra="forbid",
        json_schema_extra={
            "oneOf": [
                {"required": ["scene"], "properties": {"scene": {"type": "object"}}},
                {"required": ["scenes"], "properties": {"scenes": {"type": "array"}}},
            ]
        },
    )

    scene: Scene | None = None
    scenes: list[Scene] | None = Field(default=None, min_length=1, max_length=MAX_ADVISE_BATCH)

    @model_validator(mode="after")
    def _one_of(self) -> AdviseRequest:
        if (self.scene is None) == (self.scenes is None):
            raise ValueError("give exactly one of scene and scenes")
        return self

    @property
    def batch(self) -> list[Scene]:
        return [self.scene] if self.scene is not None else list(self.scenes or [])


class AdviseResponse(_Model):
    advice: list[Advice] = Field(description="one per scene, in order")


class ReflectRequest(_Model):
    """One driving episode for the Reflective Evaluator: s_t, a_t, r_t and infractions per step."""

    scenario: ScenarioName
    scenes: list[Scene] = Field(min_length=1, max_length=MAX_EPISODE_STEPS)
    actions: list[ActionName] = Field(min_length=1, max_length=MAX_EPISODE_STEPS)
    rewards: list[FiniteFloat] = Field(min_length=1, max_length=MAX_EPISODE_STEPS)
    infractions: list[bool] = Field(
        min_length=1, max_length=MAX_EPISODE_STEPS, description="crash or rule violation per step"
    )
    seed: Int64 | None = None
    episode: Int64 | None = Field(default=None, ge=0)
    beta: FiniteFloat | None = Field(default=None, gt=0.0, description="Omega's infraction weight")
    delta: FiniteFloat | None = Field(default=None, gt=0.0, description="Omega flag threshold")

    @model_validator(mode="after")
    def _aligned(self) -> ReflectRequest:
        n = len(self.scenes)
        lengths = {len(self.actions), len(self.rewards), len(self.infractions)}
        if lengths != {n}:
            raise ValueError("scenes, actions, rewards and infractions must have the same length")
        for i, s in enumerate(self.scenes):
            if s.scenario != self.scenario:
                raise ValueError(f"scenes[{i}].scenario is {s.scenario!r}, not {self.scenario!r}")
        return self


class Correction(_Model):
    step: int = Field(ge=0, description="index into the episode")
    action: ActionName = Field(description="what should have been done instead")
    reason: str = Field(default="", max_length=MAX_MEMORY_TEXT)


class Reflection(_Model):
    """What f_LLM(Q_ref) returns: an analysis and {Delta Policy, Delta Prompt, Delta Constraint}."""

    analysis: str = Field(min_length=1, max_length=MAX_MEMORY_TEXT)
    delta_policy: str | None = Field(default=None, max_length=MAX_MEMORY_TEXT)
    delta_prompt: str | None = Field(default=None, max_length=MAX_MEMORY_TEXT)
    delta_constraint: str | None = Field(default=None, max_length=MAX_MEMORY_TEXT)
    corrections: list[Correction] = Field(default_factory=list)


class ReflectResponse(_Model):
    flagged: bool = Field(description="max_t Omega(s_t, a_t) >= delta")
    omega: list[float] = Field(description="Omega per step")
    max_omega: float
    delta: float
    segment: list[int] | None = Field(default=None, description="[first, last] flagged step")
    reflection: Reflection | None = None
    source: AdviceSource | None = Field(default=None, description="who reflected (rule/llm/...)")
    detail: str | None = None
    lessons: list[LessonPublic] = Field(default_factory=list)
    memory_ids: list[int] = Field(default_factory=list, description="corrected records written")
    prompt_version: str | None = None


class QueueRequest(_Model):
    """An entry of the ``teacher:requests`` stream."""

    request_id: str = Field(min_length=1, max_length=200)
    scene: Scene


class QueueResult(_Model):
    """What a worker stores under a request id: the advice, or why there is none."""

    request_id: str
    advice: Advice | None = None
    error: str | None = None
