"""Teacher service settings: ``TELLDRIVE_TEACHER_*``; the token also from TELLDRIVE_API_TOKEN.

The engine's options (backend, prompt, memory, LLM, cache, reflection) are declared once, in
``telldrive.teachers.config.EngineConfig``, which these settings extend; the service adds its
port, token and queue, and hands the engine ``engine_config()``.
"""

from __future__ import annotations

from pydantic import Field, SecretStr

from telldrive.settings import ServiceSettings, settings_config, token_field
from telldrive.teachers.config import ENV_PREFIX, EngineConfig, engine_config_of

PREFIX = ENV_PREFIX


class Settings(ServiceSettings, EngineConfig):
    model_config = settings_config(PREFIX)

    port: int = Field(default=8002, ge=1, le=65535, description="TCP port")
    api_token: SecretStr | None = token_field(PREFIX)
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

    def engine_config(self) -> EngineConfig:
        """What the engine reads; the memory service's token defaults to ``api_token``."""
        return engine_config_of(self, self.api_token)
