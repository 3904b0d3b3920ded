"""POST /decide and /decide/batch as FastAPI routes: read the body, hand it to decisions.py.

With ``fast_path`` on (the default) the fast path (fast/asgi.py) answers these two paths in front
of FastAPI, with the same functions; these routes then document the API and serve it when the
fast path is off. The handlers read ``app.state`` themselves instead of declaring
dependencies: FastAPI's dependency solver alone cost more than the forward pass.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from fastapi import APIRouter, Request, Response
from pydantic import BaseModel

from services.student.decisions import BodyTooLarge, batch_json, decide_json
from telldrive.schemas import BatchRequest, BatchResponse, DecideRequest, DecideResponse

router = APIRouter(tags=["decide"])

ERRORS = {
    422: {"description": "bad body: wrong shape, NaN or inf, unknown scenario, ..."},
    413: {"description": "body over the size limit"},
    503: {"description": "no model loaded for the scenario yet"},
}


def body_schema(model: type[BaseModel]) -> dict[str, object]:
    """The request body for OpenAPI (the handlers parse the bytes themselves)."""
    return {
        "requestBody": {
            "required": True,
            "content": {
                "application/json": {"schema": {"$ref": f"#/components/schemas/{model.__name__}"}}
            },
        }
    }


async def read_body(request: Request, limit: int) -> bytes:
    """The body, or BodyTooLarge past ``limit`` bytes (the framework's limit middleware cost
    30 us per request here, as much as the forward pass)."""
    declared = request.headers.get("content-length")
    if declared is not None and declared.isdigit() and int(declared) > limit:
        raise BodyTooLarge(f"body of {declared} bytes is over the limit of {limit} bytes")
    chunks, size = [], 0
    async for chunk in request.stream():
        size += len(chunk)
        if size > limit:
            raise BodyTooLarge(f"body is over the limit of {limit} bytes")
        chunks.append(chunk)
    return b"".join(chunks)


def _decide(state: Any, raw: bytes, t0: float) -> bytes:
    return decide_json(state.models, state.metrics, raw, t0)


def _batch(state: Any, raw: bytes, t0: float) -> bytes:
    return batch_json(state.models, state.metrics, state.settings.max_batch, raw, t0)


async def _answer(request: Request, work: Callable[[Any, bytes, float], bytes]) -> Response:
    """Read the body and let ``work`` answer it from the app's state."""
    t0 = time.perf_counter()
    state = request.app.state
    raw = await read_body(request, state.settings.max_body_bytes)
    return Response(work(state, raw, t0), media_type="application/json")


def _documented(path: str, body: type[BaseModel], reply: type[BaseModel], summary: str) -> Any:
    """A decision route, with its body and its errors in OpenAPI."""
    return router.post(
        path,
        response_model=reply,
        responses=ERRORS,  # type: ignore[arg-type]
        openapi_extra=body_schema(body),
        summary=summary,
    )


@_documented("/decide", DecideRequest, DecideResponse, "One decision from the student policy")
async def decide(request: Request) -> Response:
    """Give the observation (training layout) or a Scene; the reply names the action taken."""
    return await _answer(request, _decide)


@_documented("/decide/batch", BatchRequest, BatchResponse, "Many decisions at once (one scenario)")
async def decide_batch(request: Request) -> Response:
    """Observations of one scenario, answered in order, by one model version."""
    return await _answer(request, _batch)
