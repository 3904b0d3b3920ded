"""How every service builds its app: ``service_app`` (the FastAPI object with its settings,
metrics and error handlers on ``app.state``), ``background`` (the lifespan's periodic tasks,
cancelled at shutdown) and ``from_state`` (a router dependency that reads ``app.state``)."""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import AsyncIterator, Awaitable, Callable, Coroutine
from contextlib import asynccontextmanager
from typing import Any, TypeVar

from fastapi import FastAPI, Request

from services._http import errors

T = TypeVar("T")


def service_app(
    title: str,
    settings: Any,
    metrics: Any,
    lifespan: Callable[[Any], Any],
    *,
    description: str = "",
    app_class: type[FastAPI] = FastAPI,
    body_limit: bool = True,
    refusals: dict[type[Exception], int] | None = None,
    install_errors: Callable[[FastAPI], None] | None = None,
) -> FastAPI:
    """The service's app: ``settings`` and ``metrics`` on ``app.state``, the shared error
    bodies (``refusals``: the service's own exceptions and their status; ``install_errors``
    replaces ``errors.install`` for a service that counts its errors), and, with
    ``body_limit``, a 413 for bodies over ``settings.max_body_bytes``."""
    kw: dict[str, Any] = {"max_body_size": settings.max_body_bytes} if body_limit else {}
    app = app_class(title=title, version="1", description=description, lifespan=lifespan, **kw)
    app.state.settings = settings
    app.state.metrics = metrics
    if install_errors is not None:
        install_errors(app)
    else:
        errors.install(app, refusals)
    return app


@asynccontextmanager
async def background(*jobs: Coroutine[Any, Any, Any]) -> AsyncIterator[list[asyncio.Task[Any]]]:
    """Run ``jobs`` as tasks for the ``async with`` block; at its end, cancel them and wait."""
    tasks = [asyncio.create_task(job) for job in jobs]
    try:
        yield tasks
    finally:
        for task in tasks:
            task.cancel()
        for task in tasks:
            with contextlib.suppress(asyncio.CancelledError):
                await task


def from_state(name: str, kind: type[T]) -> Callable[[Request], Awaitable[T]]:
    """A dependency that returns ``app.state.<name>``. ``async``: FastAPI runs a plain ``def``
    dependency in its thread pool, a thread hop per request (about 0.6 ms per /decide here)."""

    async def get(request: Request) -> T:
        value: T = getattr(request.app.state, name)
        return value

    get.__name__ = f"get_{name}"
    return get
