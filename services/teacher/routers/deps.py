"""Dependencies shared by the routers: the engine, the metrics, the bearer-token check."""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Request

from services.teacher.metrics import TeacherMetrics
from services.teacher.settings import Settings
from telldrive.service_auth import AUTH, require_token
from telldrive.teachers.engine import TeacherEngine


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


__all__ = ["AUTH", "require_token"]
