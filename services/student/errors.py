"""Error bodies: ``{"detail": ..., "message": "one line"}``, always serializable; causes counted.

pydantic's errors echo the input (a NaN, say), which JSON cannot encode: the stock 422 handler
would answer 500 to a NaN. Service errors map here too, so routers stay thin.
"""

from __future__ import annotations

from typing import Any

from fastapi import Request, status
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

from services.student.serving import BadObservation, ModelRefused, NoModel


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


def _count(request: Request, why: str) -> None:
    request.app.state.metrics.errors.labels(cause=why).inc()


def _body(status_code: int, detail: Any, text: str, **kw: Any) -> JSONResponse:
    return JSONResponse(status_code=status_code, content={"detail": detail, "message": text}, **kw)


async def validation_error_handler(request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, RequestValidationError)
    errors = clean_errors(list(exc.errors()))
    _count(request, cause(errors))
    return _body(status.HTTP_422_UNPROCESSABLE_CONTENT, errors, message(errors))


async def bad_observation_handler(request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, BadObservation)
    _count(request, exc.cause)
    return _body(status.HTTP_422_UNPROCESSABLE_CONTENT, str(exc), str(exc))


async def no_model_handler(request: Request, exc: Exception) -> JSONResponse:
    _count(request, "no_model")
    return _body(status.HTTP_503_SERVICE_UNAVAILABLE, str(exc), str(exc))


async def refused_handler(request: Request, exc: Exception) -> JSONResponse:
    return _body(status.HTTP_409_CONFLICT, str(exc), str(exc))


async def http_error_handler(request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, StarletteHTTPException)
    if exc.status_code == status.HTTP_413_CONTENT_TOO_LARGE:
        _count(request, "body_too_large")
    elif exc.status_code == status.HTTP_401_UNAUTHORIZED:
        _count(request, "unauthorized")
    return _body(exc.status_code, exc.detail, str(exc.detail), headers=exc.headers)


def install(app: Any) -> None:
    app.add_exception_handler(StarletteHTTPException, http_error_handler)
    app.add_exception_handler(RequestValidationError, validation_error_handler)
    app.add_exception_handler(BadObservation, bad_observation_handler)
    app.add_exception_handler(NoModel, no_model_handler)
    app.add_exception_handler(ModelRefused, refused_handler)
