"""/healthz, /readyz and /metrics."""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable
from typing import Any

from fastapi import APIRouter, Request, Response
from prometheus_client import CONTENT_TYPE_LATEST, generate_latest
from pydantic import BaseModel, Field

from services._http.health import Check, Health, add_probes
from services.teacher.routers.deps import MetricsDep
from telldrive import queues
from telldrive.memory_client import MemoryServiceError
from telldrive.teachers.engine import TeacherEngine

router = APIRouter(tags=["ops"])

#: Longest wait for the memory service or Redis in a readiness check [s]: /readyz answers
#: within the dashboard's and compose's timeouts.
PROBE_TIMEOUT_S = 1.0


class EndpointView(BaseModel):
    url: str
    state: str = Field(description="unknown (not reached yet), ok, failing")
    since: float = Field(description="unix time of the last change of state")
    last_error: str | None
    failures: int = Field(description="calls and probes that failed, in all")


class TeacherHealth(Health):
    backend: str
    model: str | None = Field(description="the LLM's model name (openai backend)")
    prompt_version: str
    memory: bool = Field(description="a memory service is configured")
    queue_workers: int
    cache_entries: int
    llm: EndpointView | None = Field(default=None, description="the LLM endpoint (openai)")


async def _memory_check(engine: TeacherEngine) -> Check:
    assert engine.memory is not None and engine.config.memory_url is not None
    url = engine.config.memory_url
    try:
        await engine.memory.readyz(timeout=min(engine.config.memory_timeout_s, PROBE_TIMEOUT_S))
    except MemoryServiceError as exc:
        why = "unreachable" if exc.status_code is None else "not ready"
        return Check(ok=False, detail=f"{why} at {url}: {exc.message}", required=False)
    return Check(ok=True, detail=f"ready at {url}", required=False)


async def _redis_check(redis: Any) -> Check:
    from redis.exceptions import RedisError

    try:
        await asyncio.wait_for(redis.ping(), PROBE_TIMEOUT_S)
    except (RedisError, OSError, TimeoutError) as exc:
        return Check(ok=False, detail=f"unreachable: {exc}", required=False)
    return Check(ok=True, detail="answers", required=False)


async def report(request: Request, fresh: bool) -> TeacherHealth:
    """Ready when the backend answers (the rule backend always does). The memory service and
    Redis are parts it advises without: degraded when they fail. ``fresh`` (readiness) probes
    the LLM endpoint when it was not heard from lately, the memory service and Redis; liveness
    reports what the last probes found."""
    engine: TeacherEngine = request.app.state.engine
    s = engine.config
    seen: dict[str, Check] = request.app.state.probed
    if fresh:
        redis = getattr(request.app.state, "redis", None)
        parts: dict[str, Awaitable[Check]] = {}
        if engine.memory is not None:
            parts["memory"] = _memory_check(engine)
        if redis is not None:
            parts["redis"] = _redis_check(redis)
        backend = engine.llm.probe() if engine.llm is not None else asyncio.sleep(0)
        found, _ = await asyncio.gather(asyncio.gather(*parts.values()), backend)
        seen.update(zip(parts, found, strict=True))
    checks: dict[str, Check] = {}
    llm = None
    if engine.llm is None:
        checks["backend"] = Check(ok=True, detail="rule teacher")
    else:
        h = engine.llm.health
        checks["backend"] = Check(ok=h.ok, detail=h.describe())
        llm = EndpointView(
            url=h.url, state=h.state, since=h.since, last_error=h.last_error, failures=h.failures
        )
    if engine.memory is not None:
        checks["memory"] = seen.get(
            "memory", Check(ok=True, detail=f"{s.memory_url} (not probed yet)", required=False)
        )
    if "redis" in seen:
        checks["redis"] = seen["redis"]
    ok_state = (
        f"advising with the {s.backend} teacher"
        if llm is None
        else f"advising with {s.openai_model}"
    )
    return TeacherHealth.build(
        "teacher",
        checks,
        ok_state,
        backend=s.backend,
        model=s.openai_model if s.backend == "openai" else None,
        prompt_version=engine.prompt_version,
        memory=s.memory_url is not None,
        queue_workers=len(getattr(request.app.state, "worker_names", [])),
        cache_entries=len(engine.cache),
        llm=llm,
    )


add_probes(
    router,
    report,
    TeacherHealth,
    ready_when="its backend answers (the rule backend always does; an LLM endpoint after a "
    "successful call or probe, not while it fails); an unreachable memory service or Redis "
    "leaves it ready and degraded",
)


@router.get("/metrics", summary="Prometheus text format")
async def metrics_text(request: Request, metrics: MetricsDep) -> Response:
    redis = getattr(request.app.state, "redis", None)
    if redis is not None:
        await _group_metrics(redis, metrics)
    return Response(generate_latest(metrics.registry), media_type=CONTENT_TYPE_LATEST)


async def _group_metrics(redis: Any, metrics: Any) -> None:
    """The queue's shared counts (queues.STATS) and pending entries; skipped if Redis is down."""
    from redis.exceptions import RedisError

    try:
        metrics.shared.update(await redis.hgetall(queues.ADVICE_STATS))
        stats = await redis.hgetall(queues.STATS)
        try:
            pending = int((await redis.xpending(queues.REQUESTS, queues.GROUP))["pending"])
        except RedisError:  # no group yet
            pending = 0
    except (RedisError, OSError):
        return
    for key, value in stats.items():
        name = key.decode() if isinstance(key, bytes) else str(key)
        metrics.group_entries.labels(outcome=name).set(int(value))
    metrics.group_pending.set(pending)
