"""Prometheus metrics of one app instance (own registry: several apps can live in one process).

The two series updated on every decision, the request counter and the server-time histogram,
are ``DecisionSeries`` (prometheus_client's ``Counter`` and ``Histogram``: the reference) or,
with ``fast_path`` on, the speed layer's ``DecisionStats`` collector
(services/student/fast/collector.py), which exports the same text for a fraction of the cost.
"""

from __future__ import annotations

from prometheus_client import CollectorRegistry, Counter, Histogram

from services._http.metrics import Series
from services.student.fast.collector import DecisionStats

#: Server time of a decision is tens of microseconds: buckets from 10 us.
LATENCY_BUCKETS = (
    0.00001, 0.000025, 0.00005, 0.0001, 0.00025, 0.0005, 0.001, 0.0025, 0.005, 0.01, 0.05, 0.25
)  # fmt: skip

DECISIONS = "telldrive_student_decisions"
DECISIONS_HELP = "answered decision requests, by endpoint, scenario and model version"
LATENCY = "telldrive_student_decide_seconds"
LATENCY_HELP = "server time of a decision request (parse to reply), by scenario and model version"


class DecisionSeries:
    """``telldrive_student_decisions_total{endpoint, scenario, version}`` and the histogram
    ``telldrive_student_decide_seconds{scenario, version}``, as prometheus_client objects."""

    def __init__(self, registry: CollectorRegistry) -> None:
        labels = ["endpoint", "scenario", "version"]
        self.counter = Counter(DECISIONS, DECISIONS_HELP, labels, registry=registry)
        self.histogram = Histogram(
            LATENCY, LATENCY_HELP, labels[1:], buckets=LATENCY_BUCKETS, registry=registry
        )

    def record(self, endpoint: str, scenario: str, version: str, n: int, seconds: float) -> None:
        """One request that answered ``n`` decisions in ``seconds`` of server time."""
        self.counter.labels(endpoint, scenario, version).inc(n)
        self.histogram.labels(scenario, version).observe(seconds)


class StudentMetrics:
    def __init__(self, fast: bool = True) -> None:
        """``fast``: the decision series from the speed layer's collector."""
        s = Series("student")
        self.registry = s.registry
        self.decisions: DecisionStats | DecisionSeries
        if fast:
            self.decisions = DecisionStats(
                (DECISIONS, DECISIONS_HELP), (LATENCY, LATENCY_HELP), LATENCY_BUCKETS
            )
            self.registry.register(self.decisions)
        else:
            self.decisions = DecisionSeries(self.registry)
        self.errors = s.counter(
            "errors",
            "refused requests by cause: shape, non_finite, unknown_scenario, validation, "
            "body_too_large, no_model, unauthorized",
            "cause",
        )
        self.version = s.gauge(
            "model_version", "model version served per scenario (0: none)", "scenario"
        )
        self.reloads = s.counter(
            "reloads",
            "reload attempts by scenario and outcome (loaded, refused)",
            "scenario",
            "status",
        )
