"""Liveness and readiness, the same on every service: ``GET /healthz`` and ``GET /readyz``.

- ``/healthz``, liveness: 200 whenever the process serves, its state in the body (say, the
  student's "no model yet"); a supervisor restarts a process only when this does not answer.
- ``/readyz``, readiness: the same body; 200 when the service can do its job, 503 until then.
  A part it can do without (the teacher's memory) makes it ``degraded``: ready, 200, with the
  part named in ``degraded``.

A service describes itself with checks (``Check``); ``Health.build`` turns them into the body:
``status`` ``ok`` (ready, nothing degraded), ``degraded`` or ``not_ready``, and ``state``, one
line. ``add_probes`` adds both routes, documented (503 included) in the service's OpenAPI.
Liveness reports what the service knows; readiness may look again first (``fresh``: the teacher
probes its LLM endpoint and its memory service).
"""

from __future__ import annotations

import inspect
from collections.abc import Awaitable, Callable
from typing import Any, Literal, Self

from fastapi import APIRouter, Request
from fastapi.responses import JSONResponse
from pydantic import BaseModel, ConfigDict, Field
from starlette.concurrency import run_in_threadpool

Status = Literal["ok", "degraded", "not_ready"]


class Check(BaseModel):
    """One thing a service needs (``required``) or can do without (degraded when it fails)."""

    model_config = ConfigDict(frozen=True)

    ok: bool
    detail: str = Field(description="one line: what was found")
    required: bool = Field(
        default=True, description="false: the service does its job without it (degraded)"
    )


class Health(BaseModel):
    """The body of GET /healthz and GET /readyz on every service; services add their fields."""

    service: str
    status: Status = Field(
        description="ok: ready; degraded: ready, a part it can do without fails; "
        "not_ready: it cannot do its job yet (/readyz answers 503)"
    )
    ready: bool
    state: str = Field(description="one line for a human, e.g. 'no model yet'")
    degraded: list[str] = Field(
        default_factory=list, description="the parts that fail while the service stays ready"
    )
    checks: dict[str, Check] = Field(default_factory=dict)

    @classmethod
    def build(cls, service: str, checks: dict[str, Check], ok_state: str, **fields: Any) -> Self:
        """The body from the checks: not ready while a required one fails."""
        failing = [n for n, c in checks.items() if c.required and not c.ok]
        degraded = [n for n, c in checks.items() if not c.required and not c.ok]
        if failing:
            status: Status = "not_ready"
            state = "; ".join(checks[n].detail for n in failing)
        elif degraded:
            status = "degraded"
            state = "degraded: " + "; ".join(f"{n}: {checks[n].detail}" for n in degraded)
        else:
            status, state = "ok", ok_state
        return cls(
            service=service,
            status=status,
            ready=not failing,
            state=" ".join(state.split()),
            degraded=degraded,
            checks=checks,
            **fields,
        )


#: ``report(request, fresh)``: the body, sync or async; ``fresh`` (readiness) may look again.
Report = Callable[[Request, bool], Health | Awaitable[Health]]


async def _run(report: Report, request: Request, fresh: bool) -> Health:
    if inspect.iscoroutinefunction(report):
        body = await report(request, fresh)
    else:  # a report that reads files or a database: off the event loop
        body = await run_in_threadpool(report, request, fresh)
    assert isinstance(body, Health)
    return body


def add_probes(
    router: APIRouter,
    report: Report,
    model: type[Health] = Health,
    ready_when: str = "it can do its job",
) -> None:
    """GET /healthz (always 200) and GET /readyz (200 when ready, else 503) on ``router``.

    ``report(request, fresh)`` (sync or async) builds the body; ``ready_when`` says, in the
    OpenAPI, when the service is ready."""

    async def healthz(request: Request) -> JSONResponse:
        body = await _run(report, request, False)
        return JSONResponse(body.model_dump(mode="json"))

    async def readyz(request: Request) -> JSONResponse:
        body = await _run(report, request, True)
        return JSONResponse(body.model_dump(mode="json"), status_code=200 if body.ready else 503)

    router.add_api_route(
        "/healthz",
        healthz,
        methods=["GET"],
        response_model=model,
        summary="Liveness: 200 while the process serves, its state in the body",
        description="Always 200 while the service answers; `status` and `state` say whether "
        f"it is ready (it is when {ready_when}). Readiness is GET /readyz.",
        tags=["ops"],
    )
    router.add_api_route(
        "/readyz",
        readyz,
        methods=["GET"],
        response_model=model,
        summary="Readiness: 200 when it can do its job, 503 until then",
        description=f"Ready when {ready_when}. A part it can do without fails: still 200, "
        "`status` degraded and the part in `degraded`.",
        responses={503: {"model": model, "description": f"not ready (ready when {ready_when})"}},
        tags=["ops"],
    )
