"""/healthz and /metrics."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Request, Response
from prometheus_client import CONTENT_TYPE_LATEST, generate_latest

from services.teacher.routers.deps import EngineDep, MetricsDep
from telldrive import queues

router = APIRouter(tags=["ops"])


@router.get("/healthz", summary="Liveness and configuration")
def healthz(request: Request, engine: EngineDep) -> dict[str, Any]:
    s = engine.settings
    return {
        "status": "ok",
        "backend": s.backend,
        "model": s.openai_model if s.backend == "openai" else None,
        "prompt_version": engine.prompt_version,
        "memory": s.memory_url is not None,
        "queue_workers": len(getattr(request.app.state, "worker_names", [])),
        "cache_entries": len(engine.cache),
    }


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
