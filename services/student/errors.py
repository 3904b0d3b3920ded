"""Error bodies: ``{"detail": ..., "message": "one line"}``, always serializable; causes counted.

pydantic's errors echo the input (a NaN, say), which JSON cannot encode: the stock 422 handler
would answer 500 to a NaN. ``reply_for`` is the one mapping from a service exception to a status
and body; the FastAPI handlers and the ASGI fast path both use it, so routers stay thin.
"""

from __future__ import annotations

import json
from typing import Any

from fastapi import Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import Response
from starlette.exceptions import HTTPException as StarletteHTTPException

from services.student.decisions import BodyTooLarge, InvalidBody
from services.student.metrics import StudentMetrics
from services.student.serving import BadObservation, ModelRefused, NoModel

Reply = tuple[int, bytes, list[tuple[bytes, bytes]]]


def _loc(loc: tuple[Any, ...]) -> list[str | int]:
    # pydantic names union branches by type ('list[...]', 'function-after[...]'); drop those.
    return [p for p in loc if isinstance(p, int) or "[" not in p]


def clean_errors(errors: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [{"loc": _loc(tuple(e["loc"])), "msg": str(e["msg"]), "type": e["type"]} for e in errors]


def message(errors: list[dict[str, Any]]) -> str:
    parts = [".".join(str(p) for p in e["loc"]) + f": {e['msg']}" for e in errors[:3]]
    more = f" (and {len(errors) - 3} more)" if len(errors) > 3 else ""
    return "; ".join(parts) + more


def cause(errors: list[dict[str, Any]]) -> str:
    for e in errors:
        if e["type"] == "finite_number":
            return "non_finite"
        if e["type"] == "literal_error" and e["loc"][-1:] == ["scenario"]:
            return "unknown_scenario"
    return "validation"


def _body(detail: Any, text: str) -> bytes:
    return json.dumps({"detail": detail, "message": text}).encode()


def reply_for(exc: Exception, metrics: StudentMetrics) -> Reply | None:
    """(status, JSON body, extra headers) for a service exception; None: not ours (a bug)."""
    if isinstance(exc, InvalidBody | RequestValidationError):
        errors = clean_errors(list(exc.errors if isinstance(exc, InvalidBody) else exc.errors()))
        metrics.errors.labels(cause=cause(errors)).inc()
        return 422, _body(errors, message(errors)), []
    if isinstance(exc, BadObservation):
        metrics.errors.labels(cause=exc.cause).inc()
        return 422, _body(str(exc), str(exc)), []
    if isinstance(exc, BodyTooLarge):
        metrics.errors.labels(cause="body_too_large").inc()
        return 413, _body(str(exc), str(exc)), []
    if isinstance(exc, NoModel):
        metrics.errors.labels(cause="no_model").inc()
        return 503, _body(str(exc), str(exc)), []
    if isinstance(exc, ModelRefused):
        return 409, _body(str(exc), str(exc)), []
    if isinstance(exc, StarletteHTTPException):
        if exc.status_code == 413:
            metrics.errors.labels(cause="body_too_large").inc()
        elif exc.status_code == 401:
            metrics.errors.labels(cause="unauthorized").inc()
        headers = [(k.lower().encode(), v.encode()) for k, v in (exc.headers or {}).items()]
        return exc.status_code, _body(exc.detail, str(exc.detail)), headers
    return None


async def handler(request: Request, exc: Exception) -> Response:
    reply = reply_for(exc, request.app.state.metrics)
    if reply is None:  # not reached: only the types above are registered
        raise exc
    status, body, headers = reply
    return Response(
        body,
        status_code=status,
        media_type="application/json",
        headers={k.decode(): v.decode() for k, v in headers},
    )


def install(app: Any) -> None:
    for kind in (
        StarletteHTTPException,
        RequestValidationError,
        InvalidBody,
        BadObservation,
        BodyTooLarge,
        NoModel,
        ModelRefused,
    ):
        app.add_exception_handler(kind, handler)
