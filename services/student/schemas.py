"""Request and response bodies of the student service (JSON, documented in its OpenAPI)."""

from __future__ import annotations

from typing import Annotated, Any

from pydantic import BaseModel, ConfigDict, Field, model_validator

from telldrive.registry import golden_observation
from telldrive.schemas import ScenarioName, Scene

#: A float that JSON NaN / Infinity (or an overflowing 1e999) never passes.
FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]
MAX_ROWS = 64  # generous bounds before the exact shape check against the model
Row = Annotated[list[FiniteFloat], Field(max_length=MAX_ROWS)]
Observation = Annotated[
    list[Row],
    Field(
        max_length=MAX_ROWS,
        description="the training layout: 18 rows of 7 features in [-1, 1], the 10 rows of "
        "highway-env's Kinematics observation (row 0 the ego vehicle, then the nearest "
        "vehicles: presence, x, y, vx, vy, cos_h, sin_h; absent vehicles are rows of zeros) "
        "and the 8 ego-state rows (docs/scenarios.md); a model trained with ego_state false "
        "takes the 10 Kinematics rows alone (GET /models says each model's shape)",
    ),
]

_EXAMPLE_OBS: list[Any] = [[round(float(v), 3) for v in row] for row in golden_observation((18, 7))]


class _Model(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")


class DecideRequest(_Model):
    """One decision: the scenario and either its observation or a Scene."""

    model_config = ConfigDict(
        frozen=True,
        extra="forbid",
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
        if self.scene is not None and self.scene.scenario != self.scenario:
            raise ValueError(
                f"scene.scenario is {self.scene.scenario!r} but scenario is {self.scenario!r}"
            )
        return self


class BatchRequest(_Model):
    model_config = ConfigDict(
        frozen=True,
        extra="forbid",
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
