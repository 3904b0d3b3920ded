"""The student's error mappings, with each cause counted; the bodies come from
``services._http.errors`` (``{"detail": ..., "message": "one line"}``, always JSON).

``reply_for`` is the one mapping from a service exception to a status and body; the FastAPI
handlers and the ASGI fast path both use it, so routers stay thin.
"""

from __future__ import annotations

from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import Response
from starlette.exceptions import HTTPException as StarletteHTTPException

from services._http import errors
from services.student.decisions import BodyTooLarge, InvalidBody
from services.student.metrics import StudentMetrics
from services.student.serving import BadObservation, ModelRefused, NoModel

Reply = tuple[int, bytes, list[tuple[bytes, bytes]]]


def cause(errors: list[dict[str, Any]]) -> str:
    for e in errors:
        if e["type"] == "finite_number":
            return "non_finite"
        if e["type"] == "literal_error" and e["loc"][-1:] == ["scenario"]:
            return "unknown_scenario"
    return "validation"


def reply_for(exc: Exception, metrics: StudentMetrics) -> Reply | None:
    """(status, JSON body, extra headers) for a service exception; None: not ours (a bug)."""
    if isinstance(exc, InvalidBody | RequestValidationError):
        found = errors.clean_errors(exc.errors if isinstance(exc, InvalidBody) else exc.errors())
        metrics.errors.labels(cause=cause(found)).inc()
        return 422, errors.error_bytes(found, errors.message(found)), []
    if isinstance(exc, BadObservation):
        metrics.errors.labels(cause=exc.cause).inc()
        return 422, errors.error_bytes(str(exc)), []
    if isinstance(exc, BodyTooLarge):
        metrics.errors.labels(cause="body_too_large").inc()
        return 413, errors.error_bytes(str(exc)), []
    if isinstance(exc, NoModel):
        metrics.errors.labels(cause="no_model").inc()
        return 503, errors.error_bytes(str(exc)), []
    if isinstance(exc, ModelRefused):
        return 409, errors.error_bytes(str(exc)), []
    if isinstance(exc, StarletteHTTPException):
        if exc.status_code == 413:
            metrics.errors.labels(cause="body_too_large").inc()
        elif exc.status_code == 401:
            metrics.errors.labels(cause="unauthorized").inc()
        headers = [(k.lower().encode(), v.encode()) for k, v in (exc.headers or {}).items()]
        return exc.status_code, errors.error_bytes(exc.detail), headers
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


KINDS: tuple[type[Exception], ...] = (
    StarletteHTTPException,
    RequestValidationError,
    InvalidBody,
    BadObservation,
    BodyTooLarge,
    NoModel,
    ModelRefused,
)


def install(app: FastAPI) -> None:
    # the shared handlers, replaced by ours for the two shared kinds: ours count the cause
    errors.install(app, dict.fromkeys(KINDS, handler))
