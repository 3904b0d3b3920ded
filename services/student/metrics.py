"""Prometheus metrics of one app instance (own registry: several apps can live in one process)."""

from __future__ import annotations

from typing import Any

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram

#: Server time of a decision is tens of microseconds: buckets from 10 us.
LATENCY_BUCKETS = (
    0.00001, 0.000025, 0.00005, 0.0001, 0.00025, 0.0005, 0.001, 0.0025, 0.005, 0.01, 0.05, 0.25
)  # fmt: skip


class StudentMetrics:
    def __init__(self) -> None:
        self.registry = CollectorRegistry()
        self.requests = Counter(
            "telldrive_student_decisions",
            "answered decision requests, by endpoint, scenario and model version",
            ["endpoint", "scenario", "version"],
            registry=self.registry,
        )
        self.latency = Histogram(
            "telldrive_student_decide_seconds",
            "server time of a decision request (parse to reply), by scenario and model version",
            ["scenario", "version"],
            buckets=LATENCY_BUCKETS,
            registry=self.registry,
        )
        self.errors = Counter(
            "telldrive_student_errors",
            "refused requests by cause: shape, non_finite, unknown_scenario, validation, "
            "body_too_large, no_model, unauthorized",
            ["cause"],
            registry=self.registry,
        )
        self.version = Gauge(
            "telldrive_student_model_version",
            "model version served per scenario (0: none)",
            ["scenario"],
            registry=self.registry,
        )
        self.reloads = Counter(
            "telldrive_student_reloads",
            "reload attempts by scenario and outcome (loaded, refused)",
            ["scenario", "status"],
            registry=self.registry,
        )
        self._children: dict[tuple[str, str, str], tuple[Any, Any]] = {}

    def decision(self, endpoint: str, scenario: str, version: str) -> tuple[Any, Any]:
        """(request counter, latency histogram) of one label set; looked up once, then cached."""
        key = (endpoint, scenario, version)
        pair = self._children.get(key)
        if pair is None:
            pair = (
                self.requests.labels(endpoint, scenario, version),
                self.latency.labels(scenario, version),
            )
            self._children[key] = pair
        return pair
