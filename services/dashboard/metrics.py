"""The dashboard's own Prometheus metrics (own registry: several apps can live in one process)."""

from __future__ import annotations

from prometheus_client import CollectorRegistry, Counter, Histogram


class DashboardMetrics:
    def __init__(self) -> None:
        self.registry = r = CollectorRegistry()
        self.scrapes = Counter(
            "telldrive_dashboard_scrapes",
            "service scrapes by service and outcome (up, degraded, not_ready, down)",
            ["service", "outcome"],
            registry=r,
        )
        self.scrape_seconds = Histogram(
            "telldrive_dashboard_scrape_seconds",
            "time to scrape every service once",
            buckets=(0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0),
            registry=r,
        )
        self.training_errors = Counter(
            "telldrive_dashboard_training_errors",
            "training sources that could not be read, by source (trainer, local)",
            ["source"],
            registry=r,
        )
