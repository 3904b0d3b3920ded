"""Dependencies shared by the routers: the model set, the metrics, the bearer-token check
(``async``, from ``services._http.app.from_state``: no thread hop per /decide)."""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends

from services._http.app import from_state
from services._http.auth import AUTH
from services.student.metrics import StudentMetrics
from services.student.serving import ModelSet

get_models = from_state("models", ModelSet)
get_metrics = from_state("metrics", StudentMetrics)

ModelsDep = Annotated[ModelSet, Depends(get_models)]
MetricsDep = Annotated[StudentMetrics, Depends(get_metrics)]


__all__ = ["AUTH"]
