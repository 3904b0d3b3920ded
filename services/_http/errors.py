"""One error body for every service: ``{"detail": ..., "message": "one line"}``, always JSON.

- a request that fails validation: 422, ``detail`` the list of ``{"loc", "msg", "type"}`` (never
  the input: pydantic echoes it, and a NaN in it would make the stock handler answer 500),
  ``message`` the first three as ``loc: msg``;
- an ``HTTPException`` (404, 405, 413, 401, a route's own 409 ...): its status, ``detail`` as
  raised, ``message`` the same as text;
- a service's own exceptions: registered by the service with ``install(app, {Kind: status})``
  (``detail`` and ``message``: the exception's text) or with a handler of its own that builds the
  body with ``error_body`` / ``error_bytes``.
"""

from __future__ import annotations

import json
import math
from collections.abc import Awaitable, Callable, Iterable, Mapping
from typing import Any

from fastapi import FastAPI, Request, status
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response
from pydantic import BaseModel, Field
from starlette.exceptions import HTTPException as StarletteHTTPException

Handler = Callable[[Request, Exception], Awaitable[Response]]

#: Errors that only say "this union branch has the wrong shape" (a list for a single record, an
#: object for a batch): noise next to the real error of the branch the client meant.
_SHAPE_ERRORS = {"list_type", "model_type", "dict_type", "model_attributes_type"}


class ErrorBody(BaseModel):
    """The body of every 4xx/5xx a service answers itself."""

    detail: Any = Field(description="the validation errors ({loc, msg, type}), or a text")
    message: str = Field(description="one line for a human")


def _loc(loc: Iterable[Any]) -> list[str | int]:
    # pydantic names union branches by type ('list[...]', 'function-after[...]'); drop those.
    return [p for p in loc if isinstance(p, int) or "[" not in str(p)]


def clean_errors(errors: Iterable[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """pydantic's errors as ``{"loc", "msg", "type"}`` (no input, no context: always JSON).

    Where a body is a union (one record or a batch), the errors of the branches the client did
    not mean ("expected a list") are dropped when another branch has a real error."""
    raw = list(errors)
    out = [{"loc": _loc(e["loc"]), "msg": str(e["msg"]), "type": str(e["type"])} for e in raw]
    tagged = [any(isinstance(p, str) and "[" in p for p in e["loc"]) for e in raw]
    if any(tagged):
        meant = [
            c
            for c, e, t in zip(out, raw, tagged, strict=True)
            if not (t and e["type"] in _SHAPE_ERRORS and len(c["loc"]) <= 1)
        ]
        out = meant or out
    return out


def message(errors: list[dict[str, Any]]) -> str:
    """The first three errors as ``loc: msg``, on one line."""
    parts = [".".join(str(p) for p in e["loc"]) + f": {e['msg']}" for e in errors[:3]]
    more = f" (and {len(errors) - 3} more)" if len(errors) > 3 else ""
    return "; ".join(parts) + more


def _jsonable(value: Any) -> Any:
    """``value`` with every non-finite float and unknown object as text: JSON can encode it."""
    if isinstance(value, float):
        return value if math.isfinite(value) else str(value)
    if value is None or isinstance(value, str | int | bool):
        return value
    if isinstance(value, Mapping):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    return str(value)


def _one_line(text: str) -> str:
    return " ".join(text.split())


def error_body(detail: Any, text: str | None = None) -> dict[str, Any]:
    """``{"detail": detail, "message": text}``; the message defaults to the detail as text."""
    detail = _jsonable(detail)
    return {"detail": detail, "message": _one_line(str(detail) if text is None else text)}


def error_bytes(detail: Any, text: str | None = None) -> bytes:
    """``error_body`` encoded (for an ASGI fast path that writes bytes itself)."""
    return json.dumps(error_body(detail, text)).encode()


def error_response(
    status_code: int, detail: Any, text: str | None = None, headers: Mapping[str, str] | None = None
) -> JSONResponse:
    return JSONResponse(error_body(detail, text), status_code=status_code, headers=headers)


def validation_reply(exc: RequestValidationError | Iterable[Mapping[str, Any]]) -> dict[str, Any]:
    """The 422 body of a validation failure (``RequestValidationError`` or pydantic's list)."""
    errors = clean_errors(exc.errors() if isinstance(exc, RequestValidationError) else exc)
    return error_body(errors, message(errors))


async def validation_error_handler(_request: Request, exc: Exception) -> Response:
    assert isinstance(exc, RequestValidationError)
    return JSONResponse(validation_reply(exc), status_code=status.HTTP_422_UNPROCESSABLE_CONTENT)


async def http_error_handler(_request: Request, exc: Exception) -> Response:
    assert isinstance(exc, StarletteHTTPException)
    return error_response(exc.status_code, exc.detail, headers=exc.headers)


def status_handler(status_code: int) -> Handler:
    """A handler answering ``status_code`` with the exception's text as detail and message."""

    async def handle(_request: Request, exc: Exception) -> Response:
        return error_response(status_code, str(exc))

    return handle


async def internal_error_handler(_request: Request, exc: Exception) -> Response:
    """A bug (a 500 always is one): the same body shape, no internals; Starlette logs the
    traceback after this answer."""
    return error_response(
        status.HTTP_500_INTERNAL_SERVER_ERROR,
        f"internal error ({type(exc).__name__}); the service's log has the traceback",
    )


def install(
    app: FastAPI, extra_handlers: Mapping[type[Exception], int | Handler] | None = None
) -> None:
    """The shared handlers (validation, HTTPException, any other exception as a 500 with the
    same body), then the service's own: an exception type mapped to a status, or to a handler
    (which may replace a shared one)."""
    app.add_exception_handler(Exception, internal_error_handler)
    app.add_exception_handler(StarletteHTTPException, http_error_handler)
    app.add_exception_handler(RequestValidationError, validation_error_handler)
    for kind, how in (extra_handlers or {}).items():
        app.add_exception_handler(kind, status_handler(how) if isinstance(how, int) else how)
