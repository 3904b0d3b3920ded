"""``telldrive teacher ...``: queue workers of the teacher service, without HTTP.

``worker`` runs ``--workers`` consumers of the ``teacher:requests`` stream in one process (they
share one engine: one LLM concurrency limit, one cache). For more CPU, start the command several
times: every consumer of every process joins the same group. The HTTP service can run the same
consumers in its lifespan instead (``TELLDRIVE_TEACHER_QUEUE_WORKERS``).
"""

from __future__ import annotations

import asyncio
import importlib
import signal
from typing import Any

import typer

from telldrive.cli.common import fail

teacher_app = typer.Typer(
    help="The LLM teacher: queue workers (the HTTP service is `telldrive serve teacher`).",
    no_args_is_help=True,
    add_completion=False,
)


@teacher_app.command("worker")
def worker_cmd(
    redis_url: str | None = typer.Option(
        None, "--redis-url", help="default: TELLDRIVE_TEACHER_REDIS_URL"
    ),
    workers: int = typer.Option(1, "--workers", help="consumers in this process"),
    backend: str | None = typer.Option(None, help="rule or openai (default: the settings')"),
) -> None:
    """Answer teacher requests from Redis until SIGTERM; settings from TELLDRIVE_TEACHER_*."""
    from pydantic import ValidationError

    from telldrive.validation import one_line

    if workers < 1:
        fail(f"--workers must be >= 1, got {workers}")
    settings_mod: Any = importlib.import_module("services.teacher.settings")
    overrides: dict[str, Any] = {"queue_workers": workers}
    if redis_url is not None:
        overrides["redis_url"] = redis_url
    if backend is not None:
        overrides["backend"] = backend
    try:
        settings = settings_mod.Settings(**overrides)
    except ValidationError as exc:
        fail(f"settings: {one_line(exc)}")
    if not settings.redis_url:
        fail("no Redis: give --redis-url or set TELLDRIVE_TEACHER_REDIS_URL")
    asyncio.run(_serve_queue(settings))


async def _serve_queue(settings: Any) -> None:
    # Like `telldrive serve`, a launch command: it loads the service's worker entry by name.
    worker_mod: Any = importlib.import_module("services.teacher.worker")
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)

    def ready(_engine: Any) -> None:
        typer.echo(
            f"teacher worker: {settings.queue_workers} consumer(s), backend {settings.backend}",
            err=True,
        )

    await worker_mod.serve(settings, stop, on_ready=ready)
