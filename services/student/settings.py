"""Student service settings: ``TELLDRIVE_STUDENT_*``; the token also from TELLDRIVE_API_TOKEN."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, SecretStr

from telldrive.registry import CHANNEL
from telldrive.schemas import SCENARIOS, ScenarioName
from telldrive.settings import ServiceSettings, settings_config, token_field

PREFIX = "TELLDRIVE_STUDENT_"

Engine = Literal["numpy", "torch"]


class Settings(ServiceSettings):
    model_config = settings_config(PREFIX)

    port: int = Field(default=8003, ge=1, le=65535, description="TCP port")
    api_token: SecretStr | None = token_field(PREFIX)
    registry: str = Field(default="models", description="model registry directory")
    scenarios: list[ScenarioName] = Field(
        default_factory=lambda: list(SCENARIOS), description="scenarios to serve"
    )
    redis_url: str | None = Field(
        default=None, description="Redis for 'model published' messages; unset: no pub/sub"
    )
    channel: str = Field(default=CHANNEL, description="pub/sub channel of registry changes")
    poll_s: float = Field(
        default=0.0, ge=0.0, description="also check the registry pointers this often [s]; 0: off"
    )
    engine: Engine = Field(
        default="numpy",
        description="numpy: the policy compiled to preallocated numpy ops (fastest measured; "
        "services/student/fast/); torch: eager PyTorch, the reference",
    )
    obs_shape: tuple[int, int] | None = Field(
        default=None,
        description="observation shape every served model must take; null: the shape of the "
        "model's scenario layout ([18, 7]; [10, 7] for a model trained with ego_state false)",
    )
    fast_path: bool = Field(
        default=True,
        description="the speed layer (services/student/fast/): answer POST /decide[/batch] in "
        "a fast path in front of FastAPI (same code and errors, without FastAPI's per-request "
        "machinery, its OpenTelemetry spans included), write /decide replies from a template and "
        "count decisions in a light collector; false: the reference path (FastAPI routes, "
        "pydantic replies, prometheus_client's Counter and Histogram), the same answers",
    )
    max_batch: int = Field(default=1024, ge=1, description="observations per /decide/batch")
    max_body_bytes: int = Field(
        default=1024 * 1024, ge=1024, description="requests with larger bodies get 413 [bytes]"
    )
    golden_atol: float = Field(
        default=1e-4, gt=0.0, description="tolerance against the output recorded at publish"
    )
