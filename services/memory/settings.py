"""Memory service settings: ``TELLDRIVE_MEMORY_*``; the token also from TELLDRIVE_API_TOKEN.

The store's options (file, capacity, dedup, dims, durability) are declared once, in
``telldrive.memory.config.StoreConfig``, which these settings extend; the service adds its
port, token and hit-flush period, and opens the store with ``store_config()``.
"""

from __future__ import annotations

from pydantic import Field, SecretStr

from telldrive.memory.config import ENV_PREFIX, StoreConfig, store_config_of
from telldrive.settings import ServiceSettings, settings_config, token_field

PREFIX = ENV_PREFIX


class Settings(ServiceSettings, StoreConfig):
    model_config = settings_config(PREFIX)

    port: int = Field(default=8001, ge=1, le=65535, description="TCP port")
    api_token: SecretStr | None = token_field(PREFIX)
    hit_flush_s: float = Field(
        default=1.0, gt=0.0, description="how often hit counts reach SQLite [s]"
    )

    def store_config(self) -> StoreConfig:
        """What the store reads."""
        return store_config_of(self)
