"""What the memory store reads: ``StoreConfig``.

One declaration of these options: the memory service's ``Settings`` (``TELLDRIVE_MEMORY_*``)
extend this model and open the store with ``settings.store_config()``; a trainer holding a local
SQLite memory builds one directly, or with ``StoreConfig.from_env`` reads what the service would.
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field
from pydantic_settings import BaseSettings

from telldrive.schemas import ScenarioName
from telldrive.settings import settings_config

#: The memory service's variables: ``TELLDRIVE_MEMORY_<FIELD>``.
ENV_PREFIX = "TELLDRIVE_MEMORY_"


class StoreConfig(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")

    db_path: str = Field(default="memory.sqlite3", description="SQLite file (the source of truth)")
    capacity: int = Field(
        default=20, ge=0, description="records kept per scenario (the paper's 20); 0: unlimited"
    )
    dedup_similarity: float = Field(
        default=0.99,
        gt=0.0,
        le=1.0,
        description="a record this similar with the same action is updated",
    )
    dims: dict[ScenarioName, int] = Field(
        default_factory=dict,
        description="feature length per scenario; unset: telldrive.driving.FEATURE_DIM",
    )
    synchronous: Literal["NORMAL", "FULL"] = Field(
        default="FULL",
        description="SQLite synchronous mode: FULL fsyncs every commit (power-loss safe)",
    )
    busy_timeout_s: float = Field(default=30.0, gt=0.0, description="wait for another writer [s]")

    @classmethod
    def from_env(cls, **given: Any) -> StoreConfig:
        """The fields not ``given`` from ``TELLDRIVE_MEMORY_*``, as the memory service reads
        them (``telldrive memory seed --db`` writes with the service's capacity and dedup)."""
        return store_config_of(_StoreEnv(**given))


class _StoreEnv(BaseSettings, StoreConfig):
    model_config = settings_config(ENV_PREFIX)


def store_config_of(settings: StoreConfig) -> StoreConfig:
    """The store's part of a settings object that extends StoreConfig."""
    return StoreConfig(**{name: getattr(settings, name) for name in StoreConfig.model_fields})
