"""``telldrive serve NAME``: one service under uvicorn."""

from __future__ import annotations

import importlib
import importlib.util

import typer

from telldrive.cli.common import (
    fail,
)

SERVICES = ("memory", "teacher", "student", "trainer", "dashboard")


def serve_cmd(
    name: str = typer.Argument(..., help=f"service: {', '.join(SERVICES)}"),
    host: str | None = typer.Option(None, help="bind address (default: the service's settings)"),
    port: int | None = typer.Option(None, help="TCP port (default: the service's settings)"),
    access_log: bool = typer.Option(
        False, help="log every request (costly on the student's hot path)"
    ),
) -> None:
    """Start a service (uvicorn); settings come from the environment (TELLDRIVE_<NAME>_*)."""
    if name not in SERVICES:
        fail(f"unknown service {name!r}; expected one of {', '.join(SERVICES)}")
    if port is not None and not 0 < port < 65536:
        fail(f"--port must be in 1..65535, got {port}")
    if importlib.util.find_spec(f"services.{name}") is None:
        fail(f"service {name!r} is not implemented in this version")
    import uvicorn
    from pydantic import ValidationError

    from telldrive.validation import one_line

    try:
        application = importlib.import_module(f"services.{name}.app").create_app()
    except ValidationError as exc:
        fail(f"settings of {name}: {one_line(exc)}")
    settings = getattr(application.state, "settings", None)
    bind = host or str(getattr(settings, "host", "127.0.0.1"))
    tcp = port or int(getattr(settings, "port", 8000))
    uvicorn.run(application, host=bind, port=tcp, log_level="info", access_log=access_log)
