"""The memory service: ``create_app(settings)``; the store (``telldrive.memory``) opens in the
lifespan."""

from __future__ import annotations

import asyncio
import logging
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

from fastapi import FastAPI

from services._http.app import background, service_app
from services.memory.metrics import MemoryMetrics
from services.memory.routers import lessons, memories, ops
from services.memory.settings import Settings
from telldrive.memory import InvalidInput, MemoryStore, NotFound

log = logging.getLogger("telldrive.memory")

DESCRIPTION = """\
The teacher's **Memory Repository** (TeLL-Drive, Algorithm 1): past scenes as feature vectors
z, with the action taken, the reasoning and the outcome, retrieved by cosine similarity; and the
lessons (constraint, prompt, policy) that reflection produces.

Mutating endpoints require `Authorization: Bearer <token>` when `TELLDRIVE_API_TOKEN` is set.
"""


async def _flush_hits_forever(store: MemoryStore, every_s: float) -> None:
    while True:
        await asyncio.sleep(every_s)
        try:
            await asyncio.to_thread(store.flush_hits)
        except Exception:  # a busy database must not kill the loop; the next round retries
            log.exception("flushing hit counts failed")


def create_app(settings: Settings | None = None) -> FastAPI:
    settings = settings or Settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        store = await asyncio.to_thread(MemoryStore(settings.store_config()).open)
        app.state.store = store
        app.state.metrics.set_counts(store.index.counts())
        try:
            async with background(_flush_hits_forever(store, settings.hit_flush_s)):
                yield
        finally:
            await asyncio.to_thread(store.close)

    app = service_app(
        "TeLL-Drive memory",
        settings,
        MemoryMetrics(),
        lifespan,
        description=DESCRIPTION,
        refusals={InvalidInput: 422, NotFound: 404},  # the store's refusals
    )
    for module in (memories, lessons, ops):
        app.include_router(module.router)
    return app
