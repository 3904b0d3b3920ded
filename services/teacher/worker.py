"""Queue worker: ``teacher:requests`` (Redis Stream, consumer group) -> advice under request id.

Each consumer loops: reclaim entries that a dead consumer left pending (XAUTOCLAIM), read its
own pending entries once at start (id ``0``), then new ones (``>``). For every entry it stores
the result with SET NX under the request id and XACKs only after that, so a crash between read
and ack redelivers the entry, and a redelivered entry whose result exists is just acked
(idempotent on request id). An entry delivered ``max_deliveries`` times goes to the dead-letter
stream with an error result, so a client waiting on it gets an answer instead of a timeout.
Outcomes are counted in this process' metrics and in the group's ``queues.STATS`` hash (all
processes; results and their ``answered`` count are stored by one script).

``serve`` is the entry of ``telldrive teacher worker``: the engine (``telldrive.teachers``) and
the consumers, without HTTP.
"""

from __future__ import annotations

import asyncio
import logging
import os
import socket
import time
from collections.abc import Callable
from typing import Any

from pydantic import ValidationError

from services._http.app import background
from services.teacher import shared
from services.teacher.metrics import TeacherMetrics
from services.teacher.settings import Settings
from telldrive import queues
from telldrive.schemas import QueueRequest, QueueResult
from telldrive.teachers.engine import TeacherEngine, open_engine

log = logging.getLogger("telldrive.teacher.worker")


def consumer_name(prefix: str, index: int) -> str:
    return f"{prefix or socket.gethostname() + '-' + str(os.getpid())}-{index}"


async def ensure_group(redis: Any) -> None:
    from redis.exceptions import ResponseError

    try:
        await redis.xgroup_create(queues.REQUESTS, queues.GROUP, id="0", mkstream=True)
    except ResponseError as exc:
        if "BUSYGROUP" not in str(exc):
            raise


class Worker:
    """One consumer of the group; run several side by side (in one process or many)."""

    def __init__(
        self,
        engine: TeacherEngine,
        redis: Any,
        name: str,
        settings: Settings,
        metrics: TeacherMetrics,
    ) -> None:
        self.engine = engine
        self.redis = redis
        self.name = name
        self.settings = settings
        self.metrics = metrics
        self._pending_done = False
        self._next_claim = 0.0
        self._store = redis.register_script(queues.STORE_RESULTS)

    async def _count(self, outcome: str, n: int = 1) -> None:
        """In this process' metrics and in the group's shared STATS hash."""
        if n:
            self.metrics.queue.labels(outcome=outcome).inc(n)
            await self.redis.hincrby(queues.STATS, outcome, n)

    async def run(self, stop: asyncio.Event | None = None) -> None:
        await ensure_group(self.redis)
        stop = stop or asyncio.Event()
        while not stop.is_set():
            try:
                await self.step()
            except asyncio.CancelledError:
                raise
            except Exception:  # Redis restarting, say: the entries stay pending; retry
                log.exception("worker %s: step failed; retrying", self.name)
                await asyncio.sleep(0.5)

    async def step(self) -> int:
        """Reclaim, then read and handle one batch; returns the entries handled."""
        s = self.settings
        claimed: list[queues.Entry] = []
        now = time.monotonic()
        if now >= self._next_claim:  # nothing can be claimable sooner than claim_idle_ms / 2
            self._next_claim = now + min(max(s.claim_idle_ms / 2000, 0.05), 5.0)
            raw = await self.redis.xautoclaim(
                queues.REQUESTS,
                queues.GROUP,
                self.name,
                s.claim_idle_ms,
                start_id="0-0",
                count=s.batch_size,
            )
            claimed = queues.entries(raw[1])
            if len(claimed) == s.batch_size:
                self._next_claim = now  # more may be waiting
        if claimed:
            await self._count("reclaimed", len(claimed))
            await self.handle(claimed, redelivered=True)
        if not self._pending_done:  # a restarted consumer reads its own pending entries first
            got = await self.redis.xreadgroup(
                queues.GROUP, self.name, {queues.REQUESTS: "0"}, count=s.batch_size
            )
            own = queues.entries(got[0][1]) if got else []
            if not own:
                self._pending_done = True
            else:
                await self.handle(own, redelivered=True)
                return len(claimed) + len(own)
        got = await self.redis.xreadgroup(
            queues.GROUP, self.name, {queues.REQUESTS: ">"}, count=s.batch_size, block=s.block_ms
        )
        fresh = queues.entries(got[0][1]) if got else []
        if fresh:
            await self.handle(fresh, redelivered=False)
        return len(claimed) + len(fresh)

    async def _deliveries(self, entry_ids: list[str]) -> dict[str, int]:
        counts: dict[str, int] = {}
        for entry_id in entry_ids:
            rows = await self.redis.xpending_range(
                queues.REQUESTS, queues.GROUP, min=entry_id, max=entry_id, count=1
            )
            counts[entry_id] = int(rows[0]["times_delivered"]) if rows else 0
        return counts

    async def handle(self, entries: list[queues.Entry], redelivered: bool) -> None:
        s = self.settings
        deliveries = await self._deliveries([e.entry_id for e in entries]) if redelivered else {}
        requests: list[tuple[queues.Entry, QueueRequest]] = []
        done: list[str] = []
        for e in entries:
            try:
                req = queues.decode_request(e.body)
            except ValidationError as exc:
                await self._count("invalid")
                await self._dead_letter(e, f"invalid request: {exc.errors()[:1]}", None)
                done.append(e.entry_id)
                continue
            if deliveries.get(e.entry_id, 0) > s.max_deliveries:
                await self._count("dead_letter")
                await self._dead_letter(
                    e, f"delivered {deliveries[e.entry_id]} times", req.request_id
                )
                done.append(e.entry_id)
                continue
            requests.append((e, req))
        if redelivered and requests:  # idempotent: a stored result means it was answered
            exists = await self.redis.mget([queues.result_key(r.request_id) for _, r in requests])
            for (e, _), value in zip(list(requests), exists, strict=True):
                if value is not None:
                    done.append(e.entry_id)
            await self._count("duplicate", sum(v is not None for v in exists))
            requests = [(e, r) for (e, r), v in zip(requests, exists, strict=True) if v is None]
        advice = await self.engine.advise([r.scene for _, r in requests])
        await shared.record(self.redis, advice)
        if requests:  # SET NX each result and count the stored ones, in one script
            keys = [queues.result_key(r.request_id) for _, r in requests]
            values = [
                QueueResult(request_id=r.request_id, advice=a).model_dump_json()
                for (_, r), a in zip(requests, advice, strict=True)
            ]
            answered = int(
                await self._store(keys=[*keys, queues.STATS], args=[*values, s.result_ttl_s])
            )
            self.metrics.queue.labels(outcome="answered").inc(answered)
            if len(requests) - answered:
                self.metrics.queue.labels(outcome="duplicate").inc(len(requests) - answered)
            done += [e.entry_id for e, _ in requests]
        if done:  # only now: every result above is stored
            await self.redis.xack(queues.REQUESTS, queues.GROUP, *done)

    async def _dead_letter(self, e: queues.Entry, why: str, request_id: str | None) -> None:
        body = e.body if isinstance(e.body, str) else e.body.decode(errors="replace")
        await self.redis.xadd(
            queues.DEAD_LETTER,
            {"entry_id": e.entry_id, "reason": why, queues.FIELD: body},
            maxlen=queues.STREAM_MAXLEN,
            approximate=True,
        )
        if request_id is not None:
            result = QueueResult(request_id=request_id, error=f"dead-lettered: {why}")
            await self.redis.set(
                queues.result_key(request_id),
                result.model_dump_json(),
                nx=True,
                ex=self.settings.result_ttl_s,
            )


async def run_workers(
    engine: TeacherEngine,
    redis: Any,
    n: int,
    stop: asyncio.Event,
    settings: Settings,
    metrics: TeacherMetrics,
) -> None:
    """``n`` consumers side by side until ``stop`` is set."""
    prefix = settings.consumer_prefix
    workers = [Worker(engine, redis, consumer_name(prefix, i), settings, metrics) for i in range(n)]
    async with background(*(w.run(stop) for w in workers)) as tasks:
        await stop.wait()
        # Let each consumer finish the batch in hand (store, then ack); cancel only stragglers.
        await asyncio.wait(tasks, timeout=settings.shutdown_grace_s)


async def serve(
    settings: Settings,
    stop: asyncio.Event,
    metrics: TeacherMetrics | None = None,
    on_ready: Callable[[TeacherEngine], None] | None = None,
) -> None:
    """``settings.queue_workers`` consumers on ``settings.redis_url`` until ``stop`` is set;
    ``on_ready`` is called once the engine is open."""
    import redis.asyncio as aioredis

    if not settings.redis_url:
        raise ValueError("the queue workers need redis_url")
    metrics = TeacherMetrics() if metrics is None else metrics
    redis = aioredis.from_url(settings.redis_url)
    try:
        async with open_engine(settings.engine_config(), metrics) as engine:
            if on_ready is not None:
                on_ready(engine)
            await run_workers(engine, redis, settings.queue_workers, stop, settings, metrics)
    finally:
        await redis.aclose()
