"""The trainer service: ``create_app(settings)``. Runs live in ``RunManager``; a background task
reaps workers and starts queued runs."""

from __future__ import annotations

import asyncio
import logging
import shutil
import tempfile
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path

from fastapi import APIRouter, FastAPI, Request, Response
from fastapi.responses import FileResponse
from prometheus_client import CONTENT_TYPE_LATEST, generate_latest
from pydantic import Field
from starlette.exceptions import HTTPException as StarletteHTTPException

from services._http.app import background, service_app
from services._http.auth import AUTH
from services._http.health import Check, Health, add_probes
from services._http.metrics import Series
from services.trainer.models import STATUSES, preload, refusal
from services.trainer.runs import MEDIA_TYPES, Conflict, NotFound, RunManager
from services.trainer.settings import Settings
from telldrive.schemas import RunRequest, RunView, Video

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
        s = Series("trainer")
        self.registry = s.registry
        labels = ("run", "scenario", "algo")
        self.runs = s.gauge("runs", "runs by status", "status")
        self.success = s.gauge(
            "eval_success_rate", "latest evaluation success rate per run", *labels
        )
        self.ret = s.gauge("eval_mean_return", "latest evaluation mean return per run", *labels)
        self.steps = s.gauge("train_steps", "env steps done per run", *labels)
        self.llm_unreachable = s.counter(
            "llm_unreachable",
            "runs with teacher llm refused because their endpoint did not answer at submission",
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
    if body.algo == "la-ppo" and body.teacher == "llm":
        _check_llm_endpoint(body, request.app.state.metrics)
    if body.steps > manager.settings.max_steps:
        raise StarletteHTTPException(
            422,
            f"steps: at most {manager.settings.max_steps} on this trainer service "
            f"(TELLDRIVE_TRAINER_MAX_STEPS), got {body.steps}",
        )
    problem = refusal(body, manager.settings)
    if problem is not None:
        raise StarletteHTTPException(422, problem)
    return manager.submit(body)


def _check_llm_endpoint(body: RunRequest, metrics: TrainerMetrics) -> None:
    """teacher llm: the endpoint must answer now, or the request is refused with its URL and
    the cause (counted), rather than a run that fails in its worker."""
    from telldrive.teachers.llm import LLMConfigError, LLMTeacher, LLMUnreachable, llm_config

    try:
        config = llm_config(body.llm_base_url, body.llm_model)
    except LLMConfigError as exc:  # the service's own environment, not the request
        raise StarletteHTTPException(503, f"teacher llm: this trainer service's {exc}") from None
    teacher = LLMTeacher(config)
    try:
        teacher.check()
    except LLMUnreachable as exc:
        metrics.llm_unreachable.inc()
        raise StarletteHTTPException(422, f"teacher llm: {exc}") from None
    finally:
        teacher.close()


@router.get("/runs", summary="All runs, oldest first, with their progress")
def list_runs(request: Request) -> list[RunView]:
    return _manager(request).views()


@router.get("/runs/{run_id}", summary="One run: status and progress")
def get_run(run_id: str, request: Request) -> RunView:
    try:
        return _manager(request).view(run_id)
    except NotFound as exc:
        raise StarletteHTTPException(404, str(exc)) from None


@router.get("/runs/{run_id}/videos", summary="The run's recorded episodes, newest first")
def list_videos(run_id: str, request: Request) -> list[Video]:
    """An evaluation episode of each new best checkpoint, while the service's ``videos``
    setting keeps it (the newest few per run)."""
    try:
        return _manager(request).videos(run_id)
    except NotFound as exc:
        raise StarletteHTTPException(404, str(exc)) from None


@router.get(
    "/runs/{run_id}/videos/{name}",
    summary="One recorded episode (MP4 or GIF)",
    response_class=FileResponse,
    responses={200: {"content": {"video/mp4": {}, "image/gif": {}}}},
)
def get_video(run_id: str, name: str, request: Request) -> FileResponse:
    try:
        path = _manager(request).video_file(run_id, name)
    except NotFound as exc:
        raise StarletteHTTPException(404, str(exc)) from None
    return FileResponse(path, media_type=MEDIA_TYPES[path.suffix], filename=path.name)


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


class TrainerHealth(Health):
    runs: dict[str, int] = Field(description="runs by status")


def _writable(directory: Path) -> Check:
    try:
        with tempfile.TemporaryFile(dir=directory, prefix=".probe-"):
            pass
    except OSError as exc:
        return Check(ok=False, detail=f"runs dir {directory} is not writable: {exc}")
    return Check(ok=True, detail=f"runs dir {directory} is writable")


def _worker(command: list[str]) -> Check:
    exe = shutil.which(command[0]) if command else None
    if exe is None:
        shown = command[0] if command else "(empty)"
        return Check(ok=False, detail=f"worker command {shown!r} is not an executable")
    return Check(ok=True, detail=f"worker command {exe}")


def report(request: Request, _fresh: bool) -> TrainerHealth:
    """Ready while its runs dir is writable, its worker command runs and the supervisor loop
    (which starts queued runs) is alive."""
    manager = _manager(request)
    supervisor: Supervisor = request.app.state.supervisor
    checks = {
        "runs_dir": _writable(manager.root),
        "worker": _worker(list(manager.settings.worker_command)),
        "supervisor": supervisor.check(),
    }
    counts = manager.counts()
    running = counts.get("running", 0)
    queued = counts.get("queued", 0)
    state = f"serving: {running} running, {queued} queued"
    return TrainerHealth.build("trainer", checks, state, runs=counts)


add_probes(
    router,
    report,
    TrainerHealth,
    ready_when="its runs dir is writable, its worker command is found and the loop that "
    "starts runs is alive",
)


@router.get("/metrics", summary="Prometheus text format")
def metrics(request: Request) -> Response:
    m: TrainerMetrics = request.app.state.metrics
    m.update(_manager(request))
    return Response(generate_latest(m.registry), media_type=CONTENT_TYPE_LATEST)


class Supervisor:
    """The loop that reaps workers and starts queued runs, and how its last round went."""

    def __init__(self) -> None:
        self.task: asyncio.Task[None] | None = None
        self.error: str | None = None  # the last round's failure; None: it went fine

    async def run(self, manager: RunManager, every_s: float) -> None:
        while True:
            try:
                await asyncio.to_thread(manager.tick)
                self.error = None
            except Exception as exc:  # a full disk must not kill the loop; the next round retries
                log.exception("supervising runs failed")
                self.error = f"{type(exc).__name__}: {exc}"
            await asyncio.sleep(every_s)

    def check(self) -> Check:
        if self.task is None or self.task.done():
            return Check(ok=False, detail="the supervisor loop is not running")
        if self.error is not None:
            return Check(ok=False, detail=f"the supervisor's last round failed: {self.error}")
        return Check(ok=True, detail="the supervisor loop runs")


def create_app(settings: Settings | None = None) -> FastAPI:
    settings = settings or Settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        manager = await asyncio.to_thread(RunManager, settings)
        await asyncio.to_thread(preload)  # the first POST /runs answers at once
        app.state.manager = manager
        supervisor: Supervisor = app.state.supervisor
        try:
            async with background(supervisor.run(manager, settings.poll_s)) as (task,):
                supervisor.task = task
                yield
        finally:
            await asyncio.to_thread(manager.shutdown)

    app = service_app(
        "TeLL-Drive trainer", settings, TrainerMetrics(), lifespan, description=DESCRIPTION
    )
    app.state.supervisor = Supervisor()
    app.include_router(router)
    return app
