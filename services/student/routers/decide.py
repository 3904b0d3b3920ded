"""POST /decide and /decide/batch: parse, pick the scenario's model once, run it, reply.

The body is parsed by pydantic straight from the raw bytes (``model_validate_json``, in Rust)
rather than through FastAPI's json.loads + validate, and the reply is serialized without a
second validation: the framework's share of a decision is most of it (bench/decide_latency.py).
The OpenAPI document still describes both bodies (``openapi_extra`` in the app). The two
handlers read ``app.state`` themselves instead of declaring dependencies: FastAPI's dependency
solver alone cost more than the forward pass.
"""

from __future__ import annotations

import time
from typing import Any, TypeVar

from fastapi import APIRouter, HTTPException, Request, Response
from fastapi.exceptions import RequestValidationError
from pydantic import BaseModel, ValidationError

from services.student.metrics import StudentMetrics
from services.student.schemas import (
    BatchRequest,
    BatchResponse,
    DecideRequest,
    DecideResponse,
    DecisionPublic,
)
from services.student.serving import BadObservation, Decision, LoadedModel, ModelSet
from services.student.settings import Settings
from telldrive.driving.observation import scene_to_observation

router = APIRouter(tags=["decide"])

M = TypeVar("M", bound=BaseModel)
ERRORS = {
    422: {"description": "bad body: wrong shape, NaN or inf, unknown scenario, ..."},
    413: {"description": "body over the size limit"},
    503: {"description": "no model loaded for the scenario yet"},
}


def body_schema(model: type[BaseModel]) -> dict[str, object]:
    return {
        "requestBody": {
            "required": True,
            "content": {
                "application/json": {"schema": {"$ref": f"#/components/schemas/{model.__name__}"}}
            },
        }
    }


async def read_body(request: Request, limit: int) -> bytes:
    """The body, or 413 past ``limit`` bytes (checked here: the framework's limit middleware
    cost 30 us per request, as much as the forward pass)."""
    declared = request.headers.get("content-length")
    if declared is not None and declared.isdigit() and int(declared) > limit:
        raise HTTPException(413, f"body of {declared} bytes is over the limit of {limit} bytes")
    chunks, size = [], 0
    async for chunk in request.stream():
        size += len(chunk)
        if size > limit:
            raise HTTPException(413, f"body is over the limit of {limit} bytes")
        chunks.append(chunk)
    return b"".join(chunks)


async def parse(request: Request, model: type[M]) -> M:
    raw = await read_body(request, request.app.state.settings.max_body_bytes)
    try:
        return model.model_validate_json(raw)
    except ValidationError as exc:
        errors = exc.errors(include_url=False, include_input=False, include_context=False)
        raise RequestValidationError([{**e, "loc": ("body", *e["loc"])} for e in errors]) from None


def _public(model: LoadedModel, d: Decision) -> dict[str, Any]:
    names = model.action_names
    return {
        "action": d.action,
        "action_name": names[d.action],
        "probabilities": dict(zip(names, d.probabilities.tolist(), strict=True)),
        "value": d.value,
    }


@router.post(
    "/decide",
    response_model=DecideResponse,
    responses=ERRORS,  # type: ignore[arg-type]
    openapi_extra=body_schema(DecideRequest),
    summary="One decision from the student policy",
)
async def decide(request: Request) -> Response:
    """Give the observation (training layout) or a Scene; the reply names the action taken."""
    t0 = time.perf_counter()
    state = request.app.state
    models: ModelSet = state.models
    metrics: StudentMetrics = state.metrics
    body = await parse(request, DecideRequest)
    model = models.get(body.scenario)  # this request stays on this model, reload or not
    if body.observation is not None:
        obs: object = body.observation
    else:
        assert body.scene is not None  # the request validator guarantees one of them
        obs = scene_to_observation(body.scene)
    decision = models.decide_one(model, obs, body.deterministic)  # type: ignore[arg-type]
    elapsed = time.perf_counter() - t0
    reply = DecideResponse.model_construct(
        scenario=body.scenario,
        model_version=model.version,
        deterministic=body.deterministic,
        server_time_ms=elapsed * 1e3,
        **_public(model, decision),
    )
    count, latency = metrics.decision("decide", body.scenario, model.version_label)
    count.inc()
    latency.observe(elapsed)
    return Response(reply.model_dump_json(), media_type="application/json")


@router.post(
    "/decide/batch",
    response_model=BatchResponse,
    responses=ERRORS,  # type: ignore[arg-type]
    openapi_extra=body_schema(BatchRequest),
    summary="Many decisions at once (one scenario)",
)
async def decide_batch(request: Request) -> Response:
    t0 = time.perf_counter()
    state = request.app.state
    models: ModelSet = state.models
    metrics: StudentMetrics = state.metrics
    settings: Settings = state.settings
    body = await parse(request, BatchRequest)
    if len(body.observations) > settings.max_batch:
        raise BadObservation(
            f"observations: at most {settings.max_batch} per batch, got {len(body.observations)}",
            "validation",
        )
    model = models.get(body.scenario)
    decisions = models.decide_batch(model, body.observations, body.deterministic)
    elapsed = time.perf_counter() - t0
    reply = BatchResponse.model_construct(
        scenario=body.scenario,
        model_version=model.version,
        deterministic=body.deterministic,
        decisions=[DecisionPublic.model_construct(**_public(model, d)) for d in decisions],
        server_time_ms=elapsed * 1e3,
    )
    count, latency = metrics.decision("batch", body.scenario, model.version_label)
    count.inc(len(decisions))
    latency.observe(elapsed)
    return Response(reply.model_dump_json(), media_type="application/json")
