"""Error bodies: ``{"detail": ..., "message": "one line"}``, always serializable (a NaN in the
input must give 422, not a 500 from encoding pydantic's echo of it)."""

from __future__ import annotations

from fastapi import FastAPI, Request, status
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException


async def _validation(_request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, RequestValidationError)
    errors = [
        {"loc": [p for p in e["loc"] if isinstance(p, int) or "[" not in str(p)], "msg": e["msg"]}
        for e in exc.errors()
    ]
    msg = "; ".join(".".join(map(str, e["loc"])) + f": {e['msg']}" for e in errors[:3])
    return JSONResponse(
        {"detail": errors, "message": msg}, status_code=status.HTTP_422_UNPROCESSABLE_CONTENT
    )


async def _http(_request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, StarletteHTTPException)
    return JSONResponse(
        {"detail": exc.detail, "message": str(exc.detail)},
        status_code=exc.status_code,
        headers=getattr(exc, "headers", None),
    )


def install(app: FastAPI) -> None:
    app.add_exception_handler(RequestValidationError, _validation)
    app.add_exception_handler(StarletteHTTPException, _http)
