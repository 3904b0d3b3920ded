"""What the Decision Engine, its LLM backend and the Reflective Evaluator read: ``EngineConfig``.

One declaration of these options: the teacher service's ``Settings`` (``TELLDRIVE_TEACHER_*``)
extend this model and hand the engine ``settings.engine_config()``; a trainer or an experiment
builds one directly, or with ``EngineConfig.from_env`` reads what the service would.
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, SecretStr, field_validator
from pydantic_settings import BaseSettings

from telldrive.names import ScenarioName
from telldrive.names import prompt_versions as prompt_versions  # re-exported
from telldrive.settings import settings_config, token_field

#: The teacher service's variables: ``TELLDRIVE_TEACHER_<FIELD>``.
ENV_PREFIX = "TELLDRIVE_TEACHER_"


class EngineConfig(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")

    backend: Literal["rule", "predictive", "openai"] = Field(
        default="rule",
        description="rule: the offline expert; predictive: the offline expert that simulates "
        "each Scene forward (telldrive.teachers.predictive: the intersection's scenes, about "
        "0.3 s each, one at a time; the rule teacher elsewhere); openai: an OpenAI-compatible LLM",
    )
    env_config: dict[ScenarioName, dict[str, Any]] = Field(
        default_factory=dict,
        description="predictive backend: the env overrides of each scenario's traffic that it "
        'advises in (JSON, e.g. {"intersection": {"traffic": {"mean_speed": 7.0, '
        '"speed_std": 1.0}}}); its model takes the traffic\'s mean speed, simulation frequency '
        "and duration from them, which a Scene does not carry; a scenario not named: its "
        "defaults",
    )
    prompt_version: str = Field(default="v1", description="template folder in teachers/prompts")
    # -- memory service (retrieval, lessons, reflection output) --------------------------
    memory_url: str | None = Field(default=None, description="memory service; unset: none")
    memory_token: SecretStr | None = Field(default=None, description="its bearer token")
    memory_timeout_s: float = Field(default=2.0, gt=0.0, description="per memory request [s]")
    k_memories: int = Field(default=3, ge=0, le=20, description="few-shot examples per prompt")
    lessons_ttl_s: float = Field(default=5.0, ge=0.0, description="lesson cache lifetime [s]")
    rule_memory: bool = Field(
        default=True,
        description="the rule and predictive backends learn from the memory service: similar "
        "past scenes "
        "(crashes, reflection's corrections) and the rule-parameter changes of constraint lessons",
    )
    retrieve_for_rule: bool = Field(
        default=False, description="build prompts (retrieval included) with the rule backend too"
    )
    # -- OpenAI-compatible backend ---------------------------------------------------------
    openai_base_url: str = Field(
        default="https://api.openai.com/v1", description="base URL ending before /chat"
    )
    openai_model: str = Field(default="gpt-4o-mini")
    openai_api_key: SecretStr | None = Field(default=None)
    temperature: float = Field(default=0.0, ge=0.0, le=2.0)
    max_tokens: int = Field(default=600, ge=16)
    timeout_s: float = Field(default=20.0, gt=0.0, description="per LLM attempt [s]")
    max_concurrency: int = Field(default=8, ge=1, description="LLM requests in flight at most")
    max_retries: int = Field(default=2, ge=0, description="retries after 429/5xx/timeouts")
    retry_base_s: float = Field(default=0.5, ge=0.0, description="first backoff (x2, jitter) [s]")
    retry_max_wait_s: float = Field(default=10.0, ge=0.0, description="Retry-After cap [s]")
    probe_interval_s: float = Field(
        default=15.0,
        ge=0.0,
        description="/readyz probes the endpoint (GET /models) when no call was heard for this "
        "long [s]",
    )
    probe_timeout_s: float = Field(default=1.0, gt=0.0, description="per probe [s]")
    # -- response cache ----------------------------------------------------------------------
    cache_size: int = Field(default=10_000, ge=0, description="cached LLM advices; 0: off")
    cache_quantum: float = Field(
        default=0.5, gt=0.0, description="scene numbers are rounded to this step for the key"
    )
    # -- Reflective Evaluator -----------------------------------------------------------------
    beta: float = Field(default=10.0, gt=0.0, description="Omega's infraction weight")
    delta: float = Field(default=1.0, gt=0.0, description="flag when max Omega >= delta")
    reflect_window: int = Field(default=5, ge=1, description="steps up to the riskiest one")

    @field_validator("env_config")
    @classmethod
    def _env_config(cls, value: dict[str, dict[str, Any]]) -> dict[str, dict[str, Any]]:
        from telldrive.driving import check_config
        from telldrive.driving.config import ConfigError

        for scenario, overrides in value.items():
            try:
                check_config(scenario, overrides)
            except ConfigError as exc:
                raise ValueError(f"{scenario}: {exc}") from None
        return value

    @classmethod
    def from_env(cls, **given: Any) -> EngineConfig:
        """The fields not ``given`` from ``TELLDRIVE_TEACHER_*``, as the teacher service reads
        them; the memory token defaults to the API token there too."""
        env = _EngineEnv(**given)
        return env.engine_config()


class _EngineEnv(BaseSettings, EngineConfig):
    model_config = settings_config(ENV_PREFIX)

    api_token: SecretStr | None = token_field(ENV_PREFIX)

    def engine_config(self) -> EngineConfig:
        return engine_config_of(self, self.api_token)


def engine_config_of(settings: EngineConfig, api_token: SecretStr | None) -> EngineConfig:
    """The engine's part of a settings object that extends EngineConfig; the memory service's
    token is ``memory_token``, else the service's own ``api_token``."""
    fields = {name: getattr(settings, name) for name in EngineConfig.model_fields}
    fields["memory_token"] = settings.memory_token or api_token
    return EngineConfig(**fields)
