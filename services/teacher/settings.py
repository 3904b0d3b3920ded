"""Teacher service settings: ``TELLDRIVE_TEACHER_*``; the token also from TELLDRIVE_API_TOKEN."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, SecretStr
from pydantic_settings import SettingsConfigDict

from telldrive.settings import ServiceSettings, token_field

PREFIX = "TELLDRIVE_TEACHER_"


class Settings(ServiceSettings):
    model_config = SettingsConfigDict(
        env_prefix=PREFIX, extra="ignore", frozen=True, populate_by_name=True
    )

    port: int = Field(default=8002, ge=1, le=65535, description="TCP port")
    api_token: SecretStr | None = token_field(PREFIX)
    backend: Literal["rule", "openai"] = Field(
        default="rule", description="rule: the offline expert; openai: an OpenAI-compatible LLM"
    )
    prompt_version: str = Field(default="v1", description="template folder in teachers/prompts")
    # -- memory service (retrieval, lessons, reflection output) --------------------------
    memory_url: str | None = Field(default=None, description="memory service; unset: none")
    memory_token: SecretStr | None = Field(default=None, description="its bearer token")
    memory_timeout_s: float = Field(default=2.0, gt=0.0, description="per memory request [s]")
    k_memories: int = Field(default=3, ge=0, le=20, description="few-shot examples per prompt")
    lessons_ttl_s: float = Field(default=5.0, ge=0.0, description="lesson cache lifetime [s]")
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
    # -- queue --------------------------------------------------------------------------------
    redis_url: str | None = Field(default=None, description="Redis for the queue; unset: none")
    queue_workers: int = Field(
        default=0, ge=0, description="queue consumers run inside the service (needs redis_url)"
    )
    consumer_prefix: str = Field(default="", description="consumer names; default host-pid")
    batch_size: int = Field(default=64, ge=1, description="entries per XREADGROUP")
    block_ms: int = Field(default=200, ge=1, description="XREADGROUP block [ms]")
    claim_idle_ms: int = Field(
        default=30_000, ge=1, description="pending this long: a consumer died; reclaim [ms]"
    )
    max_deliveries: int = Field(default=5, ge=1, description="then to the dead-letter stream")
    shutdown_grace_s: float = Field(
        default=5.0, ge=0.0, description="on stop, time to finish the batch in hand [s]"
    )
    result_ttl_s: int = Field(default=3600, ge=1, description="stored results expire [s]")
