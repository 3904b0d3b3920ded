"""Prometheus metrics of one app instance (own registry: several apps can live in one process)."""

from __future__ import annotations

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram

LATENCY_BUCKETS = (0.0001, 0.00025, 0.0005, 0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.5, 1.0)


class MemoryMetrics:
    def __init__(self) -> None:
        self.registry = CollectorRegistry()
        self.records = Gauge(
            "telldrive_memory_records",
            "records stored per scenario",
            ["scenario"],
            registry=self.registry,
        )
        self.searches = Counter(
            "telldrive_memory_searches",
            "searches per scenario",
            ["scenario"],
            registry=self.registry,
        )
        self.search_seconds = Histogram(
            "telldrive_memory_search_seconds",
            "search latency inside the service (index + row fetch)",
            buckets=LATENCY_BUCKETS,
            registry=self.registry,
        )
        self.writes = Counter(
            "telldrive_memory_writes",
            "records written, by outcome (created, updated: near-duplicate, evicted)",
            ["status"],
            registry=self.registry,
        )
        self.evictions = Counter(
            "telldrive_memory_evictions",
            "records evicted by the capacity limit",
            registry=self.registry,
        )

    def set_counts(self, counts: dict[str, int]) -> None:
        for scenario, n in counts.items():
            self.records.labels(scenario=scenario).set(n)
