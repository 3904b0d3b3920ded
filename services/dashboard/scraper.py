"""Scrapes every service's /healthz, /readyz and /metrics and keeps a short history for the live
charts.

A service's status comes from its probes (services/_http/health.py):

- ``up``: /readyz answers 2xx and lists nothing in ``degraded``;
- ``degraded``: /readyz answers 2xx and lists the parts that fail (a teacher without memory);
- ``not_ready``: /healthz answers but /readyz does not say ready (503: a student with no model
  yet, a memory whose index does not match its table);
- ``down``: /healthz does not answer.

A service without /readyz (404) is judged by its /healthz: 2xx up, else not ready.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any, Literal

import httpx
from pydantic import ValidationError

from services._http.health import Health
from services.dashboard.metrics import DashboardMetrics
from services.dashboard.promtext import Histogram, Samples
from services.dashboard.settings import Settings

log = logging.getLogger("telldrive.dashboard")

MS = 1000.0

Status = Literal["up", "degraded", "not_ready", "down"]
#: What ``Status`` counts as serving (its ``{name}_up`` history point is 1).
SERVING = ("up", "degraded")


@dataclass
class Scrape:
    """One service at one moment."""

    name: str
    url: str
    status: Status
    http_status: int | None  # of the probe that decided: /readyz (/healthz without one)
    latency_ms: float | None
    error: str | None
    samples: Samples | None
    state: str | None = None  # the probe body's one line ("no model yet")
    degraded: list[str] = field(default_factory=list)

    def health(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "url": self.url,
            "status": self.status,
            "http_status": self.http_status,
            "latency_ms": None if self.latency_ms is None else round(self.latency_ms, 2),
            "error": self.error,
            "state": self.state,
            "degraded": self.degraded,
        }


def _health(response: httpx.Response) -> Health | None:
    """The probe's body as every service writes it (services/_http/health.py); None when it is
    not one (a proxy's error page, a service from before the shared body)."""
    try:
        return Health.model_validate_json(response.content)
    except ValidationError:
        return None


def classify(
    health: httpx.Response, ready: httpx.Response | None
) -> tuple[Status, int, str | None, list[str]]:
    """(status, the deciding probe's HTTP status, state, degraded parts) from the probes."""
    probe = health if ready is None or ready.status_code == 404 else ready
    body = _health(probe)
    state = body.state if body is not None else None
    if not probe.is_success:
        return "not_ready", probe.status_code, state, []
    parts = list(body.degraded) if body is not None else []
    return ("degraded" if parts else "up"), probe.status_code, state, parts


def _ms(seconds: float | None) -> float | None:
    return None if seconds is None else round(seconds * MS, 4)


def _rate(now: float, before: float | None, dt: float) -> float | None:
    if before is None or dt <= 0:
        return None
    return max(now - before, 0.0) / dt if now >= before else now / dt  # a restart resets


ALL_ADVICE = "telldrive_teacher_all_advice_total"


def teacher_names(tea: Samples) -> tuple[str, str]:
    """The teacher's advice counter and latency histogram to read: those of every teacher
    process (queue workers included, from Redis) when the service exports them, else its own
    process' (services/teacher/shared.py)."""
    if any(True for _ in tea.select(ALL_ADVICE)):
        return ALL_ADVICE, "telldrive_teacher_all_advise_seconds"
    return "telldrive_teacher_advice_total", "telldrive_teacher_advise_seconds"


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

    async def _get(self, url: str) -> httpx.Response | httpx.HTTPError:
        try:
            return await self.client.get(url)
        except httpx.HTTPError as exc:
            return exc

    async def _one(self, name: str, url: str) -> Scrape:
        start = time.perf_counter()
        health, ready, text = await asyncio.gather(
            self._get(f"{url}/healthz"), self._get(f"{url}/readyz"), self._get(f"{url}/metrics")
        )
        if isinstance(health, httpx.HTTPError):
            self.metrics.scrapes.labels(service=name, outcome="down").inc()
            return Scrape(name, url, "down", None, None, type(health).__name__, None)
        latency = (time.perf_counter() - start) * MS
        notes: list[str] = []
        code: int | None
        state: str | None
        degraded: list[str]
        if isinstance(ready, httpx.HTTPError):  # alive, and no readiness answer: not ready
            status: Status = "not_ready"
            code, state, degraded = None, None, []
            notes.append(f"/readyz: {type(ready).__name__}")
        else:
            status, code, state, degraded = classify(health, ready)
        samples: Samples | None = None
        if isinstance(text, httpx.HTTPError):
            notes.append(f"/metrics: {type(text).__name__}")
        elif text.status_code == 200:
            try:
                samples = Samples.parse(text.text)
            except Exception as exc:  # a malformed exposition: health still counts
                notes.append(f"unreadable /metrics: {exc}")
        self.metrics.scrapes.labels(service=name, outcome=status).inc()
        error = "; ".join(notes) or None
        return Scrape(name, url, status, code, latency, error, samples, state, degraded)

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
            point[f"{name}_up"] = 1 if s.status in SERVING else 0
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
            advice, hist = teacher_names(tea)
            point.update(self._traffic("teacher", tea, tea_before, advice, hist, dt))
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
            advice, hist = teacher_names(tea)
            fallbacks = advice.replace("_advice_total", "_fallbacks_total")
            out["teacher"] = {
                "advice": tea.by(advice, "source"),
                "fallbacks": tea.by(fallbacks, "cause"),
                "latency": self._summary(tea.histogram(hist)),
                "scope": "all processes" if advice == ALL_ADVICE else "the service's process",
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
