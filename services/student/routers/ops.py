"""GET /healthz (ready when a model is loaded) and GET /metrics (Prometheus text)."""

from __future__ import annotations

from fastapi import APIRouter, Response
from fastapi.responses import JSONResponse
from prometheus_client import CONTENT_TYPE_LATEST, generate_latest

from services.student.routers.deps import MetricsDep, ModelsDep

router = APIRouter(tags=["ops"])


@router.get("/healthz", responses={503: {"description": "no model loaded yet"}})
async def healthz(models: ModelsDep) -> JSONResponse:
    served = {s: m.version for s, m in models.models.items()}
    refused = dict(models.errors)  # a copy: a reload thread may change it meanwhile
    if not served:
        return JSONResponse(
            status_code=503,
            content={
                "status": "unavailable",
                "message": "no model loaded yet: publish one with `telldrive publish`",
                "models": {},
                "errors": refused,
            },
        )
    return JSONResponse({"status": "ready", "models": served, "errors": refused})


@router.get("/metrics")
async def metrics(metrics: MetricsDep) -> Response:
    return Response(generate_latest(metrics.registry), media_type=CONTENT_TYPE_LATEST)
