"""GET /models, POST /models/reload, POST /models/rollback (the last two need the token)."""

from __future__ import annotations

import asyncio
from typing import Annotated, Any

from fastapi import APIRouter, Body
from fastapi.responses import JSONResponse
from pydantic import BaseModel

from services.student.routers.deps import AUTH, MetricsDep, ModelsDep
from services.student.serving import ReloadResult
from services.student.views import model_views, record_reloads
from telldrive.schemas import (
    ModelsResponse,
    ReloadRequest,
    ReloadResponse,
    ReloadResultPublic,
    RollbackRequest,
)

#: Control bodies are a few bytes; /decide has its own, configurable limit.
CONTROL_BODY_BYTES = 64 * 1024
router = APIRouter(prefix="/models", tags=["models"], max_body_size=CONTROL_BODY_BYTES)

REFUSED = {409: {"description": "a version failed validation (the old model keeps serving)"}}


def _public(results: list[ReloadResult]) -> list[ReloadResultPublic]:
    return [ReloadResultPublic.model_validate(r, from_attributes=True) for r in results]


@router.get("", response_model=ModelsResponse)
async def list_models(models: ModelsDep) -> ModelsResponse:
    """Served version per scenario, with the registry's pointer and versions, and the registry
    directory in use."""
    views = await asyncio.to_thread(model_views, models)
    return ModelsResponse(
        registry=models.registry_path, registry_exists=models.check_registry(), models=views
    )


def _control(path: str, reply: type[BaseModel]) -> Any:
    """A control route: it needs the token, and answers 409 when a version is refused."""
    return router.post(
        path,
        response_model=reply,
        dependencies=AUTH,
        responses=REFUSED,  # type: ignore[arg-type]
    )


@_control("/reload", ReloadResponse)
async def reload_models(
    models: ModelsDep,
    metrics: MetricsDep,
    body: Annotated[ReloadRequest | None, Body()] = None,
) -> ReloadResponse | JSONResponse:
    """Load the registry's CURRENT version of a scenario (default: all), validated first."""
    scenarios: list[str] | None = (
        [body.scenario] if body is not None and body.scenario is not None else None
    )
    results = await asyncio.to_thread(models.sync, scenarios)
    record_reloads(metrics, models, results)
    public = _public(results)
    refused = [r for r in public if r.status == "refused"]
    if refused:
        message = "; ".join(f"{r.scenario}: {r.message}" for r in refused)
        return _conflict([r.model_dump() for r in public], message)
    return ReloadResponse(results=public)


@_control("/rollback", ReloadResultPublic)
async def rollback_model(
    body: RollbackRequest, models: ModelsDep, metrics: MetricsDep
) -> ReloadResultPublic | JSONResponse:
    """Point the registry back at the version before the current one, and serve it."""
    result = await asyncio.to_thread(models.rollback, body.scenario)
    record_reloads(metrics, models, [result])
    public = _public([result])[0]
    if result.status == "refused":
        return _conflict(public.model_dump(), public.message)
    return public


def _conflict(detail: Any, message: str) -> JSONResponse:
    """409: a version was refused (the old one keeps serving); ``detail``: the results."""
    return JSONResponse(status_code=409, content={"detail": detail, "message": message})
