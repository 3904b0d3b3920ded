"""The advice of every teacher process, counted in one place: Redis (``queues.ADVICE_STATS``).

The queue workers (``telldrive teacher worker``, one process each, or containers) give most of
the advice, and each process' Prometheus counters see only its own. So every process that
advises (the service's ``POST /advise`` and each queue consumer) also adds its advice, by
source, its fallbacks, by cause, and its latency, by histogram bucket, to one Redis hash; the
service's ``/metrics`` exports the hash as ``telldrive_teacher_all_advice_total{source}``,
``telldrive_teacher_all_fallbacks_total{cause}`` and the histogram
``telldrive_teacher_all_advise_seconds``, which the dashboard reads when they are there. A Redis
that fails loses those counts, never the advice.
"""

from __future__ import annotations

import logging
import math
from collections import Counter
from collections.abc import Iterator
from typing import Any

from prometheus_client.core import CounterMetricFamily, HistogramMetricFamily
from prometheus_client.registry import Collector

from telldrive import queues
from telldrive.schemas import Advice

log = logging.getLogger("telldrive.teacher")

#: the teacher's latency histograms (its own /metrics and the advice shared on Redis) [s]
LATENCY_BUCKETS = (0.0005, 0.001, 0.0025, 0.005, 0.01, 0.05, 0.1, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0)


def bucket(seconds: float) -> str:
    """The histogram bucket (its upper bound) of one latency."""
    for b in LATENCY_BUCKETS:
        if seconds <= b:
            return repr(b)
    return "+Inf"


def tally(advice: list[Advice]) -> tuple[Counter[str], float]:
    """The hash fields to add for ``advice``, and the latency sum [s]."""
    fields: Counter[str] = Counter()
    total = 0.0
    for a in advice:
        fields[f"advice:{a.source}"] += 1
        if a.source == "fallback":
            cause = (a.detail or "unknown").split(":", 1)[0].strip() or "unknown"
            fields[f"fallback:{cause}"] += 1
        s = max(a.latency_ms, 0.0) / 1000.0
        fields[f"latency_le:{bucket(s)}"] += 1
        fields["latency_count"] += 1
        total += s
    return fields, total


async def record(redis: Any, advice: list[Advice]) -> None:
    """Add ``advice`` to the shared counts (one round trip); a Redis error is logged only."""
    if redis is None or not advice:
        return
    fields, total = tally(advice)
    try:
        pipe = redis.pipeline(transaction=False)
        for name, n in fields.items():
            pipe.hincrby(queues.ADVICE_STATS, name, n)
        pipe.hincrbyfloat(queues.ADVICE_STATS, "latency_sum", total)
        await pipe.execute()
    except Exception as exc:  # RedisError, OSError: the advice is given anyway
        log.debug("shared advice counts not updated: %s", exc)


class SharedAdvice(Collector):
    """Exports the last snapshot of the hash (``update`` at scrape time); nothing before."""

    def __init__(self) -> None:
        self.snapshot: dict[str, float] = {}

    def update(self, raw: dict[Any, Any]) -> None:
        snap: dict[str, float] = {}
        for k, v in raw.items():
            key = k.decode() if isinstance(k, bytes) else str(k)
            try:
                snap[key] = float(v)
            except (TypeError, ValueError):
                continue
        self.snapshot = snap

    def collect(self) -> Iterator[Any]:
        snap = self.snapshot
        if not snap:
            return
        advice = CounterMetricFamily(
            "telldrive_teacher_all_advice",
            "advices given by every teacher process (service and queue workers), by source",
            labels=["source"],
        )
        fallbacks = CounterMetricFamily(
            "telldrive_teacher_all_fallbacks",
            "fallbacks to the rule teacher in every teacher process, by cause",
            labels=["cause"],
        )
        for key, v in sorted(snap.items()):
            if key.startswith("advice:"):
                advice.add_metric([key[len("advice:") :]], v)
            elif key.startswith("fallback:"):
                fallbacks.add_metric([key[len("fallback:") :]], v)
        yield advice
        yield fallbacks
        cumulative, buckets = 0.0, []
        for b in (*LATENCY_BUCKETS, math.inf):
            cumulative += snap.get(f"latency_le:{bucket(b) if b != math.inf else '+Inf'}", 0.0)
            buckets.append(("+Inf" if b == math.inf else repr(b), cumulative))
        hist = HistogramMetricFamily(
            "telldrive_teacher_all_advise_seconds",
            "time to advise on one scene, in every teacher process",
        )
        hist.add_metric([], buckets, sum_value=snap.get("latency_sum", 0.0))
        yield hist
