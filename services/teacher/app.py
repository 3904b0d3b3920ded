"""The teacher service: ``create_app(settings)``; clients and queue workers open in the lifespan.

Backends: ``rule`` (the offline expert) or ``openai`` (any OpenAI-compatible endpoint). With
``redis_url`` and ``queue_workers > 0`` the service also consumes ``teacher:requests``; the
``telldrive teacher worker`` command runs the same consumers without HTTP. The engine itself
(prompt, parsing, backends, cache, reflection) is library code: ``telldrive.teachers``.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

from fastapi import FastAPI

from services._http.app import service_app
from services.teacher.metrics import TeacherMetrics
from services.teacher.routers import advice, ops
from services.teacher.settings import Settings
from services.teacher.worker import consumer_name, run_workers
from telldrive.teachers.engine import open_engine

DESCRIPTION = """\
The **LLM Teacher** of TeLL-Drive (Algorithm 1): TTCP risks, memory retrieval and lessons in a
chain-of-thought prompt, an OpenAI-compatible LLM or the rule-based expert as backend, and the
Reflective Evaluator. `POST /reflect` requires `Authorization: Bearer <token>` when
`TELLDRIVE_API_TOKEN` is set.
"""


def create_app(settings: Settings | None = None) -> FastAPI:
    settings = settings or Settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        async with open_engine(settings.engine_config(), app.state.metrics) as engine:
            app.state.engine = engine
            stop = asyncio.Event()
            task = None
            redis = None
            if settings.redis_url:  # the queue's shared counts in /metrics, and the workers
                import redis.asyncio as aioredis

                redis = aioredis.from_url(settings.redis_url)
                app.state.redis = aioredis.from_url(
                    settings.redis_url, socket_timeout=1.0, socket_connect_timeout=1.0
                )
            if redis is not None and settings.queue_workers > 0:
                n = settings.queue_workers
                app.state.worker_names = [
                    consumer_name(settings.consumer_prefix, i) for i in range(n)
                ]
                task = asyncio.create_task(
                    run_workers(engine, redis, n, stop, settings, app.state.metrics)
                )
            try:
                yield
            finally:
                stop.set()
                if task is not None:
                    with contextlib.suppress(asyncio.CancelledError):
                        await task
                if redis is not None:
                    await redis.aclose()
                    await app.state.redis.aclose()
                    app.state.redis = None

    app = service_app(
        "TeLL-Drive teacher", settings, TeacherMetrics(), lifespan, description=DESCRIPTION
    )
    app.state.worker_names = []
    app.state.redis = None
    app.state.probed = {}  # what the last readiness probes found (routers/ops.py)
    app.include_router(advice.router)
    app.include_router(ops.router)
    return app
