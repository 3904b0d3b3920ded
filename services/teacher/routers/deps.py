"""Dependencies shared by the routers: the engine, the metrics, the bearer-token check."""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends

from services._http.app import from_state
from services._http.auth import AUTH
from services.teacher.metrics import TeacherMetrics
from telldrive.teachers.engine import TeacherEngine

get_engine = from_state("engine", TeacherEngine)
get_metrics = from_state("metrics", TeacherMetrics)

EngineDep = Annotated[TeacherEngine, Depends(get_engine)]
MetricsDep = Annotated[TeacherMetrics, Depends(get_metrics)]


__all__ = ["AUTH"]
