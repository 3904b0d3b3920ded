"""/healthz and /metrics."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Request, Response
from prometheus_client import CONTENT_TYPE_LATEST, generate_latest

from services.teacher.routers.deps import EngineDep, MetricsDep

router = APIRouter(tags=["ops"])


@router.get("/healthz", summary="Liveness and configuration")
def healthz(request: Request, engine: EngineDep) -> dict[str, Any]:
    s = engine.settings
    return {
        "status": "ok",
        "backend": s.backend,
        "model": s.openai_model if s.backend == "openai" else None,
        "prompt_version": engine.prompt_version,
        "memory": s.memory_url is not None,
        "queue_workers": len(getattr(request.app.state, "worker_names", [])),
        "cache_entries": len(engine.cache),
    }


@router.get("/metrics", summary="Prometheus text format")
def metrics_text(metrics: MetricsDep) -> Response:
    return Response(generate_latest(metrics.registry), media_type=CONTENT_TYPE_LATEST)
