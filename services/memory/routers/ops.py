"""/healthz and /metrics."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Response
from prometheus_client import CONTENT_TYPE_LATEST, generate_latest

from services.memory.routers.deps import MetricsDep, StoreDep

router = APIRouter(tags=["ops"])


@router.get("/healthz", summary="Liveness, record counts, and whether the index matches them")
def healthz(store: StoreDep, metrics: MetricsDep) -> dict[str, Any]:
    info = store.status()
    metrics.set_counts(info["indexed"])
    return {"status": "ok" if info["consistent"] else "degraded", **info}


@router.get("/metrics", summary="Prometheus text format")
def metrics_text(store: StoreDep, metrics: MetricsDep) -> Response:
    metrics.set_counts(store.index.counts())
    return Response(generate_latest(metrics.registry), media_type=CONTENT_TYPE_LATEST)
