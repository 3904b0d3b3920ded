"""The trainer service: ``create_app(settings)``. Runs live in ``RunManager``; a background task
reaps workers and starts queued runs."""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Any

from fastapi import APIRouter, FastAPI, Request, Response, status
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from prometheus_client import CONTENT_TYPE_LATEST, CollectorRegistry, Gauge, generate_latest
from starlette.exceptions import HTTPException as StarletteHTTPException

from services.trainer.models import STATUSES, RunRequest, RunView
from services.trainer.runs import Conflict, NotFound, RunManager
from services.trainer.settings import Settings
from telldrive.service_auth import AUTH

log = logging.getLogger("telldrive.trainer")

DESCRIPTION = """\
Starts TeLL-Drive training runs (`telldrive train`) as worker processes, one at a time by
default (the others queue), and reports their progress from each run's `log.jsonl`. New best
checkpoints go to the model registry (and are announced on Redis) when the service is configured
with one. Mutating endpoints require `Authorization: Bearer <token>` when `TELLDRIVE_API_TOKEN`
is set.
"""


class TrainerMetrics:
    def __init__(self) -> None:
        self.registry = CollectorRegistry()
        labels = ["run", "scenario", "algo"]
        self.runs = Gauge(
            "telldrive_trainer_runs", "runs by status", ["status"], registry=self.registry
        )
        self.success = Gauge(
            "telldrive_trainer_eval_success_rate",
            "latest evaluation success rate per run",
            labels,
            registry=self.registry,
        )
        self.ret = Gauge(
            "telldrive_trainer_eval_mean_return",
            "latest evaluation mean return per run",
            labels,
            registry=self.registry,
        )
        self.steps = Gauge(
            "telldrive_trainer_train_steps",
            "env steps done per run",
            labels,
            registry=self.registry,
        )

    def update(self, manager: RunManager) -> None:
        counts = manager.counts()
        for s in STATUSES:
            self.runs.labels(status=s).set(counts.get(s, 0))
        for gauge in (self.success, self.ret, self.steps):
            gauge.clear()
        for view in manager.views():
            if view.progress is None:
                continue
            key = {"run": view.id, "scenario": view.request.scenario, "algo": view.request.algo}
            self.steps.labels(**key).set(view.progress.steps_done)
            ev = view.progress.latest_eval
            if ev is not None:
                if isinstance(ev.get("success_rate"), int | float):
                    self.success.labels(**key).set(ev["success_rate"])
                if isinstance(ev.get("mean_return"), int | float):
                    self.ret.labels(**key).set(ev["mean_return"])


def _message(errors: list[Any]) -> str:
    parts = []
    for e in errors[:3]:
        loc = ".".join(str(p) for p in e.get("loc", ()) if p != "body")
        parts.append(f"{loc}: {e.get('msg')}" if loc else str(e.get("msg")))
    return "; ".join(parts) + (f" (and {len(errors) - 3} more)" if len(errors) > 3 else "")


async def _validation_error(_request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, RequestValidationError)
    errors = [
        {"loc": list(e.get("loc", ())), "msg": str(e.get("msg")), "type": e.get("type")}
        for e in exc.errors()
    ]
    return JSONResponse(
        status_code=status.HTTP_422_UNPROCESSABLE_CONTENT,
        content={"detail": errors, "message": _message(errors)},
    )


async def _http_error(_request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, StarletteHTTPException)
    return JSONResponse(
        status_code=exc.status_code,
        content={"detail": exc.detail, "message": str(exc.detail)},
        headers=exc.headers,
    )


def _manager(request: Request) -> RunManager:
    manager: RunManager = request.app.state.manager
    return manager


router = APIRouter()


@router.post("/runs", status_code=201, dependencies=AUTH, summary="Start (or queue) a run")
def create_run(body: RunRequest, request: Request) -> RunView:
    manager = _manager(request)
    if body.algo == "la-ppo" and body.teacher == "remote" and not manager.settings.redis_url:
        raise StarletteHTTPException(
            422,
            "teacher: 'remote' asks the teacher service over Redis, and this trainer service has "
            "no redis_url (set TELLDRIVE_TRAINER_REDIS_URL)",
        )
    return manager.submit(body)


@router.get("/runs", summary="All runs, oldest first, with their progress")
def list_runs(request: Request) -> list[RunView]:
    return _manager(request).views()


@router.get("/runs/{run_id}", summary="One run: status and progress")
def get_run(run_id: str, request: Request) -> RunView:
    try:
        return _manager(request).view(run_id)
    except NotFound as exc:
        raise StarletteHTTPException(404, str(exc)) from None


@router.post(
    "/runs/{run_id}/stop",
    status_code=202,
    dependencies=AUTH,
    summary="SIGTERM the worker (it saves a checkpoint); a queued run never starts",
)
def stop_run(run_id: str, request: Request) -> RunView:
    try:
        return _manager(request).stop(run_id)
    except NotFound as exc:
        raise StarletteHTTPException(404, str(exc)) from None
    except Conflict as exc:
        raise StarletteHTTPException(409, str(exc)) from None


@router.get("/healthz", summary="Liveness and run counts")
def healthz(request: Request) -> dict[str, Any]:
    return {"status": "ok", "runs": _manager(request).counts()}


@router.get("/metrics", summary="Prometheus text format")
def metrics(request: Request) -> Response:
    m: TrainerMetrics = request.app.state.metrics
    m.update(_manager(request))
    return Response(generate_latest(m.registry), media_type=CONTENT_TYPE_LATEST)


async def _supervise(manager: RunManager, every_s: float) -> None:
    while True:
        try:
            await asyncio.to_thread(manager.tick)
        except Exception:  # a full disk must not kill the loop; the next round retries
            log.exception("supervising runs failed")
        await asyncio.sleep(every_s)


def create_app(settings: Settings | None = None) -> FastAPI:
    settings = settings or Settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        manager = await asyncio.to_thread(RunManager, settings)
        app.state.manager = manager
        task = asyncio.create_task(_supervise(manager, settings.poll_s))
        try:
            yield
        finally:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task
            await asyncio.to_thread(manager.shutdown)

    app = FastAPI(
        title="TeLL-Drive trainer",
        version="1",
        description=DESCRIPTION,
        lifespan=lifespan,
        max_body_size=settings.max_body_bytes,
    )
    app.state.settings = settings
    app.state.metrics = TrainerMetrics()
    app.add_exception_handler(RequestValidationError, _validation_error)
    app.add_exception_handler(StarletteHTTPException, _http_error)
    app.include_router(router)
    return app
