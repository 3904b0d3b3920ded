"""Dependencies shared by the routers: the model set, the metrics, the bearer-token check.

All ``async def``: FastAPI runs a plain ``def`` dependency in its thread pool, which cost about
0.6 ms per /decide here (a thread hop per dependency) for functions that only read app.state.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Request

from services.student.metrics import StudentMetrics
from services.student.serving import ModelSet
from services.student.settings import Settings
from telldrive.service_auth import AUTH, require_token


async def get_settings(request: Request) -> Settings:
    settings: Settings = request.app.state.settings
    return settings


async def get_models(request: Request) -> ModelSet:
    models: ModelSet = request.app.state.models
    return models


async def get_metrics(request: Request) -> StudentMetrics:
    metrics: StudentMetrics = request.app.state.metrics
    return metrics


SettingsDep = Annotated[Settings, Depends(get_settings)]
ModelsDep = Annotated[ModelSet, Depends(get_models)]
MetricsDep = Annotated[StudentMetrics, Depends(get_metrics)]


__all__ = ["AUTH", "require_token"]
