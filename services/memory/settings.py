"""Memory service settings: ``TELLDRIVE_MEMORY_*``; the token also from TELLDRIVE_API_TOKEN."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, SecretStr
from pydantic_settings import SettingsConfigDict

from telldrive.schemas import ScenarioName
from telldrive.settings import ServiceSettings, token_field

PREFIX = "TELLDRIVE_MEMORY_"


class Settings(ServiceSettings):
    model_config = SettingsConfigDict(
        env_prefix=PREFIX, extra="ignore", frozen=True, populate_by_name=True
    )

    port: int = Field(default=8001, ge=1, le=65535, description="TCP port")
    api_token: SecretStr | None = token_field(PREFIX)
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
    hit_flush_s: float = Field(
        default=1.0, gt=0.0, description="how often hit counts reach SQLite [s]"
    )
    busy_timeout_s: float = Field(default=30.0, gt=0.0, description="wait for another writer [s]")
