"""Error bodies: ``{"detail": ..., "message": "one line"}``, and always serializable.

pydantic's errors echo the input (a NaN, say), which JSON cannot encode: the stock 422 handler
would answer 500 to a NaN. Store errors map here too, so routers stay thin.
"""

from __future__ import annotations

from typing import Any

from fastapi import Request, status
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

from services.memory.store import InvalidInput, NotFound

# Errors that only say "this union branch has the wrong shape" (a list for a single record, an
# object for a batch): noise next to the real error of the branch the client meant.
_SHAPE_ERRORS = {"list_type", "model_type", "dict_type", "model_attributes_type"}


def _loc(loc: tuple[Any, ...]) -> list[str | int]:
    # pydantic names union branches by type ('list[...]', 'function-after[...]'); drop those.
    return [p for p in loc if isinstance(p, int) or "[" not in p]


def clean_errors(errors: list[dict[str, Any]]) -> list[dict[str, Any]]:
    out = [{"loc": _loc(tuple(e["loc"])), "msg": str(e["msg"]), "type": e["type"]} for e in errors]
    tagged = [any(isinstance(p, str) and "[" in p for p in e["loc"]) for e in errors]
    if any(tagged):
        meant = [
            c
            for c, e, t in zip(out, errors, tagged, strict=True)
            if not (t and e["type"] in _SHAPE_ERRORS and len(c["loc"]) <= 1)
        ]
        out = meant or out
    return out


def message(errors: list[dict[str, Any]]) -> str:
    parts = [".".join(str(p) for p in e["loc"]) + f": {e['msg']}" for e in errors[:3]]
    more = f" (and {len(errors) - 3} more)" if len(errors) > 3 else ""
    return "; ".join(parts) + more


async def validation_error_handler(_request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, RequestValidationError)
    errors = clean_errors(list(exc.errors()))
    return JSONResponse(
        status_code=status.HTTP_422_UNPROCESSABLE_CONTENT,
        content={"detail": errors, "message": message(errors)},
    )


async def invalid_input_handler(_request: Request, exc: Exception) -> JSONResponse:
    return JSONResponse(
        status_code=status.HTTP_422_UNPROCESSABLE_CONTENT,
        content={"detail": str(exc), "message": str(exc)},
    )


async def not_found_handler(_request: Request, exc: Exception) -> JSONResponse:
    return JSONResponse(
        status_code=status.HTTP_404_NOT_FOUND, content={"detail": str(exc), "message": str(exc)}
    )


async def http_error_handler(_request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, StarletteHTTPException)
    return JSONResponse(
        status_code=exc.status_code,
        content={"detail": exc.detail, "message": str(exc.detail)},
        headers=exc.headers,
    )


def install(app: Any) -> None:
    app.add_exception_handler(StarletteHTTPException, http_error_handler)
    app.add_exception_handler(RequestValidationError, validation_error_handler)
    app.add_exception_handler(InvalidInput, invalid_input_handler)
    app.add_exception_handler(NotFound, not_found_handler)
