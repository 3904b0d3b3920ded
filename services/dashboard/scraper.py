"""Scrapes every service's /healthz and /metrics and keeps a short history for the live charts."""

from __future__ import annotations

import asyncio
import logging
import time
from collections import deque
from dataclasses import dataclass
from typing import Any

import httpx

from services.dashboard.metrics import DashboardMetrics
from services.dashboard.promtext import Histogram, Samples
from services.dashboard.settings import Settings

log = logging.getLogger("telldrive.dashboard")

MS = 1000.0


@dataclass
class Scrape:
    """One service at one moment."""

    name: str
    url: str
    status: str  # up (healthz 2xx), degraded (answers, not 2xx), down (no answer)
    http_status: int | None
    latency_ms: float | None
    error: str | None
    samples: Samples | None

    def health(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "url": self.url,
            "status": self.status,
            "http_status": self.http_status,
            "latency_ms": None if self.latency_ms is None else round(self.latency_ms, 2),
            "error": self.error,
        }


def _ms(seconds: float | None) -> float | None:
    return None if seconds is None else round(seconds * MS, 4)


def _rate(now: float, before: float | None, dt: float) -> float | None:
    if before is None or dt <= 0:
        return None
    return max(now - before, 0.0) / dt if now >= before else now / dt  # a restart resets


class Scraper:
    def __init__(self, settings: Settings, client: httpx.AsyncClient, metrics: DashboardMetrics):
        self.settings = settings
        self.client = client
        self.metrics = metrics
        self.latest: dict[str, Scrape] = {}
        self.scraped_at: float | None = None
        self.history: deque[dict[str, Any]] = deque(maxlen=settings.history)
        self._previous: dict[str, Samples] = {}
        self._previous_at: float | None = None

    async def _one(self, name: str, url: str) -> Scrape:
        start = time.perf_counter()
        try:
            health, text = await asyncio.gather(
                self.client.get(f"{url}/healthz"), self.client.get(f"{url}/metrics")
            )
        except httpx.HTTPError as exc:
            self.metrics.scrapes.labels(service=name, outcome="down").inc()
            return Scrape(name, url, "down", None, None, type(exc).__name__, None)
        latency = (time.perf_counter() - start) * MS
        samples: Samples | None = None
        error = None
        if text.status_code == 200:
            try:
                samples = Samples.parse(text.text)
            except Exception as exc:  # a malformed exposition: health still counts
                error = f"unreadable /metrics: {exc}"
        status = "up" if health.is_success else "degraded"
        self.metrics.scrapes.labels(service=name, outcome=status).inc()
        return Scrape(name, url, status, health.status_code, latency, error, samples)

    async def scrape(self) -> None:
        """Scrape all services at once and append one history point."""
        with self.metrics.scrape_seconds.time():
            urls = self.settings.service_urls()
            done = await asyncio.gather(*(self._one(n, u) for n, u in urls.items()))
        now = time.time()
        self.latest = {s.name: s for s in done}
        self.history.append(self._point(now))
        self._previous = {s.name: s.samples for s in done if s.samples is not None}
        self._previous_at = now
        self.scraped_at = now

    async def run_forever(self) -> None:
        while True:
            try:
                await self.scrape()
            except Exception:  # never let one bad round stop the charts
                log.exception("scrape failed")
            await asyncio.sleep(self.settings.scrape_interval_s)

    # -- what the page shows ---------------------------------------------------------------

    def _samples(self, name: str) -> Samples | None:
        s = self.latest.get(name)
        return None if s is None else s.samples

    def _point(self, now: float) -> dict[str, Any]:
        dt = now - self._previous_at if self._previous_at is not None else 0.0
        point: dict[str, Any] = {"t": round(now, 3)}
        for name, s in self.latest.items():
            point[f"{name}_up"] = 1 if s.status == "up" else 0
        mem = self._samples("memory")
        if mem is not None:
            point["memory_records"] = mem.by("telldrive_memory_records", "scenario")
        stu, stu_before = self._samples("student"), self._previous.get("student")
        if stu is not None:
            point.update(
                self._traffic(
                    "student",
                    stu,
                    stu_before,
                    "telldrive_student_decisions_total",
                    "telldrive_student_decide_seconds",
                    dt,
                )
            )
            errs = "telldrive_student_errors_total"
            before = None if stu_before is None else stu_before.total(errs)
            point["student_errors_rps"] = _rate(stu.total(errs), before, dt)
        tea, tea_before = self._samples("teacher"), self._previous.get("teacher")
        if tea is not None:
            point.update(
                self._traffic(
                    "teacher",
                    tea,
                    tea_before,
                    "telldrive_teacher_advice_total",
                    "telldrive_teacher_advise_seconds",
                    dt,
                )
            )
        return point

    @staticmethod
    def _traffic(
        prefix: str, now: Samples, before: Samples | None, counter: str, hist: str, dt: float
    ) -> dict[str, Any]:
        """Request rate and latency quantiles over the last scrape interval."""
        count = now.total(counter)
        recent = now.histogram(hist).minus(None if before is None else before.histogram(hist))
        has_recent = before is not None and recent.count > 0
        return {
            f"{prefix}_rps": _rate(count, None if before is None else before.total(counter), dt),
            f"{prefix}_p50_ms": _ms(recent.quantile(0.5)) if has_recent else None,
            f"{prefix}_p95_ms": _ms(recent.quantile(0.95)) if has_recent else None,
        }

    @staticmethod
    def _summary(h: Histogram) -> dict[str, Any]:
        return {
            "count": h.count,
            "mean_ms": _ms(h.mean()),
            "p50_ms": _ms(h.quantile(0.5)),
            "p95_ms": _ms(h.quantile(0.95)),
            "p99_ms": _ms(h.quantile(0.99)),
        }

    def overview(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "scraped_at": self.scraped_at,
            "poll_ms": self.settings.poll_ms,
            "services": [s.health() for s in self.latest.values()],
        }
        mem = self._samples("memory")
        if mem is not None:
            records = mem.by("telldrive_memory_records", "scenario")
            out["memory"] = {
                "records": records,
                "records_total": sum(records.values()),
                "searches": mem.by("telldrive_memory_searches_total", "scenario"),
                "search_latency": self._summary(mem.histogram("telldrive_memory_search_seconds")),
            }
        tea = self._samples("teacher")
        if tea is not None:
            out["teacher"] = {
                "advice": tea.by("telldrive_teacher_advice_total", "source"),
                "fallbacks": tea.by("telldrive_teacher_fallbacks_total", "cause"),
                "latency": self._summary(tea.histogram("telldrive_teacher_advise_seconds")),
            }
        stu = self._samples("student")
        if stu is not None:
            out["student"] = {
                "decisions": stu.by("telldrive_student_decisions_total", "scenario"),
                "errors": stu.by("telldrive_student_errors_total", "cause"),
                "versions": stu.by("telldrive_student_model_version", "scenario"),
                "latency": self._summary(stu.histogram("telldrive_student_decide_seconds")),
            }
        out["history"] = list(self.history)
        return out
