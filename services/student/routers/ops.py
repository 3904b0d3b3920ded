"""GET /healthz (liveness), GET /readyz (ready with a model loaded), GET /metrics."""

from __future__ import annotations

from fastapi import APIRouter, Request, Response
from prometheus_client import CONTENT_TYPE_LATEST, generate_latest
from pydantic import Field

from services._http.health import Check, Health, add_probes
from services.student.routers.deps import MetricsDep
from services.student.serving import ModelSet

router = APIRouter(tags=["ops"])


class StudentHealth(Health):
    models: dict[str, int] = Field(description="served version per scenario")
    errors: dict[str, str] = Field(description="why the last reload of a scenario was refused")
    registry: str = Field(description="the model registry directory in use")


async def report(request: Request, _fresh: bool) -> StudentHealth:
    models: ModelSet = request.app.state.models
    served = {s: m.version for s, m in models.models.items()}
    refused = dict(models.errors)  # a copy: a reload thread may change it meanwhile
    exists = models.check_registry()
    path = models.registry_path
    registry = Check(
        ok=exists,
        detail=path if exists else f"registry directory {path} does not exist",
        required=False,  # the models loaded keep serving
    )
    if served:
        loaded = Check(
            ok=True, detail="serving " + ", ".join(f"{s} v{v}" for s, v in served.items())
        )
    else:
        why = "" if exists else f" (registry directory {path} does not exist)"
        loaded = Check(ok=False, detail=f"no model yet{why}: publish one with `telldrive publish`")
    return StudentHealth.build(
        "student",
        {"models": loaded, "registry": registry},
        loaded.detail,
        models=served,
        errors=refused,
        registry=path,
    )


add_probes(router, report, StudentHealth, ready_when="at least one model is loaded")


@router.get("/metrics")
async def metrics(metrics: MetricsDep) -> Response:
    return Response(generate_latest(metrics.registry), media_type=CONTENT_TYPE_LATEST)
