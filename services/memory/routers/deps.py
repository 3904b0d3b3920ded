"""Dependencies shared by the routers: the store, the metrics, the bearer-token check."""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Path, Request

from services.memory.metrics import MemoryMetrics
from services.memory.settings import Settings
from telldrive.memory import MemoryStore
from telldrive.service_auth import AUTH, require_token


def get_settings(request: Request) -> Settings:
    settings: Settings = request.app.state.settings
    return settings


def get_store(request: Request) -> MemoryStore:
    store: MemoryStore = request.app.state.store
    return store


def get_metrics(request: Request) -> MemoryMetrics:
    metrics: MemoryMetrics = request.app.state.metrics
    return metrics


#: A row id: SQLite INTEGER, so a larger number is a 422, not an overflow (500).
RecordId = Annotated[int, Path(ge=1, le=2**63 - 1)]
SettingsDep = Annotated[Settings, Depends(get_settings)]
StoreDep = Annotated[MemoryStore, Depends(get_store)]
MetricsDep = Annotated[MemoryMetrics, Depends(get_metrics)]


__all__ = ["AUTH", "require_token"]
