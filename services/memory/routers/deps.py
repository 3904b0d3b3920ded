"""Dependencies shared by the routers: the store, the metrics, the bearer-token check."""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, HTTPException, Path, Request, status
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from services.memory.metrics import MemoryMetrics
from services.memory.settings import Settings
from services.memory.store import MemoryStore

_bearer = HTTPBearer(auto_error=False, description="TELLDRIVE_API_TOKEN, when it is set")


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


def require_token(
    settings: SettingsDep,
    credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
) -> None:
    """401 unless the request carries the configured bearer token (constant-time compare)."""
    if settings.api_token is None:
        return
    presented = credentials.credentials if credentials is not None else None
    if not settings.token_matches(presented):
        raise HTTPException(
            status.HTTP_401_UNAUTHORIZED,
            "missing or wrong bearer token",
            headers={"WWW-Authenticate": "Bearer"},
        )


AUTH = [Depends(require_token)]
