"""The dashboard: ``create_app(settings)``; the HTTP client and the scrape loop live in lifespan.

GET / is the page (Chart.js, served from ./static); it polls GET /api/overview (health and the
metrics of every service, with a short history) and GET /api/training (training curves).
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any

import httpx
from fastapi import FastAPI, Request, Response
from fastapi.responses import FileResponse
from fastapi.staticfiles import StaticFiles
from prometheus_client import CONTENT_TYPE_LATEST, generate_latest
from pydantic import Field
from starlette.exceptions import HTTPException as StarletteHTTPException

from services._http.app import background, service_app
from services._http.health import Check, Health, add_probes
from services.dashboard.metrics import DashboardMetrics
from services.dashboard.scraper import Scraper
from services.dashboard.settings import Settings
from services.dashboard.training import (
    VIDEO_NAME,
    LocalRuns,
    TrainerRuns,
    TrainerUnreadable,
    merge_sources,
)

log = logging.getLogger("telldrive.dashboard")

STATIC = Path(__file__).resolve().parent / "static"


class DashboardHealth(Health):
    scraped_at: float | None = Field(description="unix time of the last scrape; null: none yet")
    services: dict[str, str] = Field(
        description="each service's status: up, degraded, not_ready, down"
    )


def _report(request: Request, _fresh: bool) -> DashboardHealth:
    """Ready while it serves; a dead scrape loop (the page would freeze) is degraded."""
    scraper: Scraper = request.app.state.scraper
    loop: asyncio.Task[None] | None = getattr(request.app.state, "scrape_loop", None)
    alive = loop is not None and not loop.done()
    check = Check(
        ok=alive,
        detail="the scrape loop runs" if alive else "the scrape loop stopped",
        required=False,
    )
    services = {s.name: s.status for s in scraper.latest.values()}
    counts = ", ".join(f"{n} {s}" for n, s in services.items()) or "nothing scraped yet"
    return DashboardHealth.build(
        "dashboard",
        {"scraper": check},
        f"serving: {counts}",
        scraped_at=scraper.scraped_at,
        services=services,
    )


def create_app(
    settings: Settings | None = None, transport: httpx.AsyncBaseTransport | None = None
) -> FastAPI:
    """The app; ``transport`` replaces the network for the upstream services (tests)."""
    settings = settings or Settings()
    metrics = DashboardMetrics()
    local = (
        LocalRuns(settings.runs_dir, settings.max_runs, settings.max_points)
        if settings.runs_dir
        else None
    )

    trainer_url = settings.service_urls().get("trainer")
    trainer = (
        TrainerRuns(trainer_url, settings.max_runs, settings.max_points) if trainer_url else None
    )

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        timeout = httpx.Timeout(settings.timeout_s, connect=min(settings.timeout_s, 0.5))
        async with httpx.AsyncClient(timeout=timeout, transport=transport) as client:
            scraper = Scraper(settings, client, metrics)
            app.state.client = client
            app.state.scraper = scraper
            async with background(scraper.run_forever()) as (loop,):
                app.state.scrape_loop = loop
                yield

    app = service_app("TeLL-Drive dashboard", settings, metrics, lifespan, body_limit=False)

    @app.get("/", include_in_schema=False)
    def index() -> FileResponse:
        return FileResponse(STATIC / "index.html", headers={"Cache-Control": "no-cache"})

    @app.get("/api/overview", summary="Health and metrics of every service, with history")
    def overview(request: Request) -> dict[str, Any]:
        scraper: Scraper = request.app.state.scraper
        return scraper.overview()

    @app.get("/api/training", summary="Training curves (trainer service and local runs)")
    async def training(request: Request) -> dict[str, Any]:
        from_trainer: list[dict[str, Any]] = []
        from_local: list[dict[str, Any]] = []
        sources: dict[str, str] = {}
        if trainer is not None:
            try:
                from_trainer = await trainer.runs(request.app.state.client)
                sources["trainer"] = "ok"
            except (httpx.HTTPError, TrainerUnreadable) as exc:
                why = str(exc) if isinstance(exc, TrainerUnreadable) else type(exc).__name__
                sources["trainer"] = f"unavailable: {why}"
                metrics.training_errors.labels(source="trainer").inc()
        if local is not None:
            try:
                from_local = await asyncio.to_thread(local.runs)
                sources["local"] = "ok"
            except OSError as exc:
                sources["local"] = f"unreadable: {exc}"
                metrics.training_errors.labels(source="local").inc()
        return {"runs": merge_sources(from_trainer, from_local), "sources": sources}

    @app.get(
        "/api/videos/{run_id}/{name}",
        summary="A training run's recorded episode, from the trainer service",
        response_class=Response,
        responses={200: {"content": {"video/mp4": {}, "image/gif": {}}}},
    )
    async def video(run_id: str, name: str, request: Request) -> Response:
        if trainer is None:
            raise StarletteHTTPException(404, "no trainer service is configured")
        if not VIDEO_NAME.fullmatch(name):
            raise StarletteHTTPException(404, f"no video {name!r}")
        try:
            r = await trainer.video(request.app.state.client, run_id, name)
        except httpx.HTTPError as exc:
            metrics.training_errors.labels(source="trainer").inc()
            raise StarletteHTTPException(
                502, f"the trainer service did not answer: {type(exc).__name__}"
            ) from None
        if r.status_code == 404:
            raise StarletteHTTPException(404, f"run {run_id!r} has no video {name!r}")
        if not r.is_success:
            raise StarletteHTTPException(502, f"the trainer service answered {r.status_code}")
        media = "image/gif" if name.endswith(".gif") else "video/mp4"
        return Response(r.content, media_type=media, headers={"Cache-Control": "max-age=3600"})

    add_probes(
        app.router,
        _report,
        DashboardHealth,
        ready_when="it serves (the page shows what it has scraped so far)",
    )

    @app.get("/metrics", summary="Prometheus text format")
    def metrics_text() -> Response:
        return Response(generate_latest(metrics.registry), media_type=CONTENT_TYPE_LATEST)

    app.mount("/static", StaticFiles(directory=STATIC), name="static")
    return app
