"""Dependencies shared by the routers: the engine, the metrics, the bearer-token check."""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, HTTPException, Request, status
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from services.teacher.engine import TeacherEngine
from services.teacher.metrics import TeacherMetrics
from services.teacher.settings import Settings

_bearer = HTTPBearer(auto_error=False, description="TELLDRIVE_API_TOKEN, when it is set")


def get_settings(request: Request) -> Settings:
    settings: Settings = request.app.state.settings
    return settings


def get_engine(request: Request) -> TeacherEngine:
    engine: TeacherEngine = request.app.state.engine
    return engine


def get_metrics(request: Request) -> TeacherMetrics:
    metrics: TeacherMetrics = request.app.state.metrics
    return metrics


SettingsDep = Annotated[Settings, Depends(get_settings)]
EngineDep = Annotated[TeacherEngine, Depends(get_engine)]
MetricsDep = Annotated[TeacherMetrics, Depends(get_metrics)]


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
