"""Models that cross a process boundary: the Scene every service exchanges, and Advice.

Everything here is JSON-serializable. "No conflict" (an infinite TTCP) is encoded as ``null``,
since JSON has no infinity.
"""

from __future__ import annotations

import math
from datetime import datetime
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from telldrive.names import SCENARIOS as SCENARIOS  # re-exported: one name for clients
from telldrive.names import Algo, ScenarioName, TeacherName
from telldrive.rl.config import TrainConfig

SCHEMA_VERSION = 1

ActionName = Literal["slow_down", "cruise", "speed_up", "turn_left", "turn_right"]
#: The paper's five high-level maneuvers, in a fixed order used for probability vectors.
ACTIONS: tuple[ActionName, ...] = ("slow_down", "cruise", "speed_up", "turn_left", "turn_right")

DangerLevel = Literal["none", "low", "medium", "high", "critical"]
ConflictKind = Literal["crossing", "following", "behind"]
AdviceSource = Literal["rule", "llm", "cache", "fallback", "predictive"]


def _same_scenario(scene: Scene | None, scenario: str | None) -> None:
    """A request's scene belongs to the request's scenario (when both are given)."""
    if scene is not None and scenario is not None and scene.scenario != scenario:
        raise ValueError(f"scene.scenario is {scene.scenario!r} but scenario is {scenario!r}")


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


class _Kinematics(_Model):
    """Where a vehicle is and how it moves, the ego vehicle's or another's."""

    lane: str = Field(description="lane index as 'from>to:id'")
    lane_id: int
    x: Bounded
    y: Bounded
    vx: Bounded
    vy: Bounded
    speed: Bounded = Field(description="[m/s]")
    heading: Bounded = Field(description="[rad]")


class EgoState(_Kinematics):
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


class VehicleState(_Kinematics):
    id: int = Field(description="index in the road's vehicle list at this instant")
    rel_x: Bounded = Field(description="longitudinal offset in the ego frame [m] (+ ahead)")
    rel_y: Bounded = Field(description="lateral offset in the ego frame [m] (+ left)")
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

MemorySource = Literal["seed", "episode", "reflection", "hindsight", "human"]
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
        _same_scenario(self.scene, self.scenario)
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
        _same_scenario(self.scene, self.scenario)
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
    model_config = ConfigDict(json_schema_extra={"examples": [{"active": False}]})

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


# -- the student service's bodies (POST /decide, /decide/batch, GET /models, reloads) --------

#: A float that JSON NaN / Infinity (or an overflowing 1e999) never passes.
MAX_OBSERVATION_ROWS = 64  # generous bounds before the exact shape check against the model
Row = Annotated[list[FiniteFloat], Field(max_length=MAX_OBSERVATION_ROWS)]
Observation = Annotated[
    list[Row],
    Field(
        max_length=MAX_OBSERVATION_ROWS,
        description="the training layout: 18 rows of 7 features in [-1, 1], the 10 rows of "
        "highway-env's Kinematics observation (row 0 the ego vehicle, then the nearest "
        "vehicles: presence, x, y, vx, vy, cos_h, sin_h; absent vehicles are rows of zeros) "
        "and the 8 ego-state rows (docs/scenarios.md); a model trained with ego_state false "
        "takes the 10 Kinematics rows alone (GET /models says each model's shape)",
    ),
]


def golden_observation(shape: tuple[int, ...]) -> np.ndarray:
    """A fixed, plausible observation (presence 1, features in [-1, 1]): the OpenAPI example
    of /decide, and what the registry checks a published model on."""
    obs = np.random.default_rng(0).uniform(-1.0, 1.0, size=shape).astype(np.float32)
    if len(shape) == 2:
        obs[:, 0] = 1.0
    return obs


_EXAMPLE_OBS: list[Any] = [[round(float(v), 3) for v in row] for row in golden_observation((18, 7))]


class DecideRequest(_Model):
    """One decision: the scenario and either its observation or a Scene."""

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {"scenario": "intersection", "observation": _EXAMPLE_OBS, "deterministic": True}
            ]
        },
    )

    scenario: ScenarioName
    observation: Observation | None = None
    scene: Scene | None = Field(
        default=None, description="instead of observation: built into one by the service"
    )
    deterministic: bool = Field(
        default=True, description="true: the most probable action; false: sample the policy"
    )

    @model_validator(mode="after")
    def _one_input(self) -> DecideRequest:
        if (self.observation is None) == (self.scene is None):
            raise ValueError("give exactly one of observation and scene")
        _same_scenario(self.scene, self.scenario)
        return self


class BatchRequest(_Model):
    model_config = ConfigDict(
        json_schema_extra={
            "examples": [{"scenario": "merge", "observations": [_EXAMPLE_OBS, _EXAMPLE_OBS]}]
        },
    )

    scenario: ScenarioName
    observations: list[Observation] = Field(
        min_length=1, description="observations in the training layout (see /decide)"
    )
    deterministic: bool = True


class DecisionPublic(_Model):
    action: int = Field(description="index in the env's action space")
    action_name: str
    probabilities: dict[str, float] = Field(description="policy probability per action name")
    value: float = Field(description="the critic's state value V(s)")


class DecideResponse(DecisionPublic):
    scenario: ScenarioName
    model_version: int
    deterministic: bool
    server_time_ms: float = Field(description="time inside the handler [ms]")


class BatchResponse(_Model):
    scenario: ScenarioName
    model_version: int
    deterministic: bool
    decisions: list[DecisionPublic]
    server_time_ms: float


class ModelPublic(_Model):
    scenario: ScenarioName
    version: int | None = Field(description="served version; null: none loaded")
    algo: str | None
    engine: str | None
    action_names: list[str]
    observation_shape: list[int] | None = Field(
        default=None, description="[rows, features] the served model takes"
    )
    ego_state: bool | None = Field(
        default=None,
        description="trained with the ego-state rows (docs/scenarios.md); false: 10 rows",
    )
    loaded_at: float | None = Field(description="unix time of the swap")
    registry_current: int | None = Field(description="the registry pointer now")
    registry_versions: list[int] = Field(description="versions published")
    last_error: str | None = Field(description="why the last reload of a version was refused")


class ModelsResponse(_Model):
    registry: str = Field(description="the model registry directory in use (absolute)")
    registry_exists: bool = Field(description="false: nothing can be loaded until it exists")
    models: list[ModelPublic]


class ReloadRequest(_Model):
    scenario: ScenarioName | None = Field(default=None, description="default: every scenario")


class RollbackRequest(_Model):
    scenario: ScenarioName


class ReloadResultPublic(_Model):
    scenario: ScenarioName
    status: str = Field(description="loaded, unchanged, refused (old model kept), missing")
    version: int | None = Field(description="served after the call")
    previous: int | None = Field(description="served before the call")
    message: str


class ReloadResponse(_Model):
    results: list[ReloadResultPublic]


def example() -> dict[str, Any]:
    return {"scenario": "intersection", "observation": _EXAMPLE_OBS}


# -- the trainer service's bodies (POST /runs, GET /runs, GET /runs/{id}/videos) ----------------

RunStatus = Literal["queued", "running", "finished", "failed", "stopped"]
_BOUNDS = ("gt", "ge", "lt", "le", "min_length", "max_length")


#: The RunRequest fields declared ``optional`` (``_option``), gathered as the class is built.
_OPTIONAL: list[str] = []


def _option(name: str, *, optional: bool = False, **own: Any) -> Any:
    """A ``RunRequest`` field declared by ``TrainConfig``'s: its default, description and
    bounds. ``optional``: null, the default, means TrainConfig's default (``RUN_OPTIONAL``).
    ``own``: the HTTP API's own tighter limits, or its own description."""
    info = TrainConfig.model_fields[name]
    kw: dict[str, Any] = {
        key: getattr(m, key) for m in info.metadata for key in _BOUNDS if hasattr(m, key)
    }
    kw["description"] = info.description
    kw.update(own)
    if optional:
        _OPTIONAL.append(name)
        kw["description"] = f"{kw['description']}; null: TrainConfig's default, {info.default!r}"
        return Field(default=None, **kw)
    if info.default_factory is not None:
        return Field(default_factory=info.default_factory, **kw)
    if info.is_required():
        return Field(**kw)
    return Field(default=info.default, **kw)


class RunRequest(BaseModel):
    """A training run: overrides of ``TrainConfig``, which declares each field's default,
    description and bounds (``_option``). The trainer service checks the whole request against
    ``TrainConfig`` and the env config keys (a 422 naming the field), and adds its own settings
    (Redis, registry, run dir): a request never names a server to contact or a path to write."""

    model_config = ConfigDict(extra="forbid")

    scenario: ScenarioName = _option("scenario")
    algo: Algo = _option("algo")
    teacher: TeacherName = _option(
        "teacher",
        description="la-ppo teacher: rule (in-process), predictive (in-process, the Scene "
        "simulated forward; about 0.3 s per state on the intersection), remote (the teacher "
        "service's queue, on the trainer's redis_url) or llm (an OpenAI-compatible endpoint, "
        "in the worker: llm_base_url, llm_model; the key from the service's environment, never "
        "the request)",
    )
    llm_base_url: str | None = _option(
        "llm_base_url",
        max_length=2000,
        pattern=r"^https?://\S+$",
        description="teacher llm: the endpoint, ending before /chat/completions (default: the "
        "service's TELLDRIVE_LLM_BASE_URL)",
    )
    llm_model: str | None = _option(
        "llm_model",
        min_length=1,
        max_length=200,
        pattern=r"^\S+$",
        description="teacher llm: the model name (default: the service's TELLDRIVE_LLM_MODEL)",
    )
    steps: int = _option("steps")
    seed: int = _option("seed", ge=0)
    env_config: dict[str, Any] = _option("env_config")
    num_envs: int = _option("num_envs")
    rollout_steps: int | None = _option("rollout_steps", optional=True)
    batch_size: int | None = _option("batch_size", optional=True)
    epochs: int | None = _option("epochs", optional=True)
    eval_every: int | None = _option("eval_every", optional=True)
    eval_episodes: int | None = _option("eval_episodes", optional=True)
    guide_prob: float | None = _option("guide_prob", optional=True)
    select_every: int | None = _option("select_every", optional=True)
    select_episodes: int | None = _option("select_episodes", optional=True)
    hindsight_every: int | None = _option("hindsight_every", optional=True)
    hindsight_episodes: int | None = _option("hindsight_episodes", optional=True, le=1000)
    hindsight_nodes: int | None = _option("hindsight_nodes", optional=True, le=100_000)
    hindsight_coef: float | None = _option("hindsight_coef", optional=True)
    teacher_params: dict[str, float] = _option("teacher_params")

    @field_validator("env_config")
    @classmethod
    def _json_only(cls, value: dict[str, Any]) -> dict[str, Any]:
        import json

        try:
            json.dumps(value, allow_nan=False)
        except ValueError as exc:
            raise ValueError(f"not JSON-serializable: {exc}") from None
        return value

    @model_validator(mode="after")
    def _llm_options(self) -> RunRequest:
        given = [n for n in ("llm_base_url", "llm_model") if getattr(self, n) is not None]
        if given and self.teacher != "llm":
            raise ValueError(f"{given[0]}: only with teacher 'llm' (teacher is {self.teacher!r})")
        return self


#: The RunRequest fields a request may leave null, for TrainConfig's default.
RUN_OPTIONAL: tuple[str, ...] = tuple(_OPTIONAL)


class Progress(BaseModel):
    steps_done: int = 0
    steps: int
    fraction: float = 0.0
    iterations: int = 0
    best_success: float | None = Field(
        default=None,
        description="the best evaluation's success rate; with select_every, the best "
        "validation's (the best checkpoint's)",
    )
    published_version: str | None = None
    latest_eval: dict[str, Any] | None = None
    latest_train: dict[str, Any] | None = None
    reflect: dict[str, Any] | None = Field(
        default=None,
        description="flagged evaluation episodes sent to the teacher's /reflect: reflect_flagged, "
        "_skipped, _sent, _failed, _lessons (the run's final count once it ends)",
    )


class RunBase(BaseModel):
    """What a run is; the stored record and the public view both extend it."""

    id: str
    status: RunStatus
    request: RunRequest
    out: str
    created_at: float
    started_at: float | None = None
    finished_at: float | None = None
    pid: int | None = None
    returncode: int | None = None
    stop_requested: bool = False
    error: str | None = None


class Video(BaseModel):
    """A recorded evaluation episode of a new best checkpoint (``telldrive train --videos``)."""

    name: str = Field(description="file name, e.g. best-step00000200-merge-seed10000.mp4")
    url: str = Field(description="where to GET it: /runs/{id}/videos/{name}")
    media_type: str = Field(description="video/mp4 or image/gif")
    step: int | None = Field(description="the training step of the checkpoint it shows")
    size_bytes: int
    modified: float = Field(description="Unix time the file was written")


class RunView(RunBase):
    progress: Progress | None = None
