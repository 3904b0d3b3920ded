"""The student service: ``create_app(settings)``; models load and watchers start in the lifespan."""

from __future__ import annotations

import gc
import logging
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Any

import torch
from fastapi import FastAPI
from fastapi.openapi.utils import get_openapi
from starlette.types import Receive, Scope, Send

from services._http.app import background, service_app
from services.student import errors
from services.student.fast.asgi import HANDLERS, Parts, answer
from services.student.metrics import StudentMetrics
from services.student.routers import decide, models, ops
from services.student.serving import ModelSet
from services.student.settings import Settings
from services.student.watcher import poll_forever, subscribe_forever, sync
from telldrive.schemas import BatchRequest, DecideRequest

log = logging.getLogger("telldrive.student")

DESCRIPTION = """\
The trained **student** policy (TeLL-Drive), served: `POST /decide` answers in tens of
microseconds of server time. Models come from the model registry (`telldrive publish`), one
current version per scenario; a Redis message on the registry channel or `POST /models/reload`
hot-swaps a new version after validating it (shapes, a golden input, finite outputs), and
`POST /models/rollback` returns to the previous one. Requests in flight finish on the model they
started with.

`/models/reload` and `/models/rollback` require `Authorization: Bearer <token>` when
`TELLDRIVE_API_TOKEN` is set.
"""


class StudentApp(FastAPI):
    """FastAPI, with POST /decide and /decide/batch answered in front of it when ``fast_path``
    is on (fast/asgi.py): the same functions and error bodies as the routes, without FastAPI's
    per-request machinery."""

    fast_parts: Parts | None = None  # set: the fast path is on

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        parts = self.fast_parts
        if parts is not None and scope["type"] == "http" and scope["method"] == "POST":
            handler = HANDLERS.get(scope["path"])
            if handler is not None:
                await answer(parts, handler, scope, receive, send)
                return
        await super().__call__(scope, receive, send)


def _openapi(app: FastAPI) -> dict[str, Any]:
    # /decide parses its body itself (see routers/decide.py); add the body schemas it refers to.
    if app.openapi_schema is None:
        schema = get_openapi(
            title=app.title, version=app.version, description=app.description, routes=app.routes
        )
        components = schema.setdefault("components", {}).setdefault("schemas", {})
        for model in (DecideRequest, BatchRequest):
            js = model.model_json_schema(ref_template="#/components/schemas/{model}")
            for name, sub in js.pop("$defs", {}).items():
                components.setdefault(name, sub)
            components[model.__name__] = js
        app.openapi_schema = schema
    return app.openapi_schema


def create_app(settings: Settings | None = None) -> FastAPI:
    settings = settings or Settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        torch.set_num_threads(1)  # a tiny network: more threads only contend (REFERENCES.md)
        model_set: ModelSet = app.state.models
        metrics: StudentMetrics = app.state.metrics
        await sync(model_set, metrics, None)
        # torch, numpy and highway-env leave ~1e6 long-lived objects: keep them out of every
        # collection, so that a request's garbage is all the collector looks at.
        gc.freeze()
        jobs = []
        if settings.redis_url:
            jobs.append(subscribe_forever(settings.redis_url, settings.channel, model_set, metrics))
        if settings.poll_s > 0:
            jobs.append(poll_forever(settings.poll_s, model_set, metrics))
        async with background(*jobs):
            yield

    app = service_app(
        "TeLL-Drive student",
        settings,
        StudentMetrics(fast=settings.fast_path),
        lifespan,
        description=DESCRIPTION,
        app_class=StudentApp,
        # no app-wide body limit: /decide checks settings.max_body_bytes itself (cheaper), the
        # control endpoints have a fixed small limit (routers/models.py); larger bodies: 413
        body_limit=False,
        install_errors=errors.install,  # the student's own: each cause counted
    )
    assert isinstance(app, StudentApp)
    app.state.models = ModelSet(settings)
    if settings.fast_path:
        app.fast_parts = Parts(settings, app.state.models, app.state.metrics)
    for module in (decide, models, ops):
        app.include_router(module.router)
    app.openapi = lambda: _openapi(app)  # type: ignore[method-assign]
    return app
