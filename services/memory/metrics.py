"""Prometheus metrics of one app instance."""

from __future__ import annotations

from services._http.metrics import Series

LATENCY_BUCKETS = (0.0001, 0.00025, 0.0005, 0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.5, 1.0)


class MemoryMetrics:
    def __init__(self) -> None:
        s = Series("memory")
        self.registry = s.registry
        self.records = s.gauge("records", "records stored per scenario", "scenario")
        self.searches = s.counter("searches", "searches per scenario", "scenario")
        self.search_seconds = s.histogram(
            "search_seconds",
            "search latency inside the service (index + row fetch)",
            LATENCY_BUCKETS,
        )
        self.writes = s.counter(
            "writes",
            "records written, by outcome (created, updated: near-duplicate, evicted)",
            "status",
        )
        self.evictions = s.counter("evictions", "records evicted by the capacity limit")

    def set_counts(self, counts: dict[str, int]) -> None:
        for scenario, n in counts.items():
            self.records.labels(scenario=scenario).set(n)
