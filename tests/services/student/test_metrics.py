"""The decision series are exported as prometheus_client's own Counter and Histogram would."""

from __future__ import annotations

import random

from prometheus_client import CollectorRegistry, Counter, Histogram, generate_latest

from services.student.metrics import (
    DECISIONS,
    DECISIONS_HELP,
    LATENCY,
    LATENCY_BUCKETS,
    LATENCY_HELP,
    StudentMetrics,
)


def test_decision_stats_export_what_counter_and_histogram_export() -> None:
    reference = CollectorRegistry()
    counter = Counter(
        DECISIONS, DECISIONS_HELP, ["endpoint", "scenario", "version"], registry=reference
    )
    histogram = Histogram(
        LATENCY, LATENCY_HELP, ["scenario", "version"], buckets=LATENCY_BUCKETS, registry=reference
    )
    metrics = StudentMetrics()
    rng = random.Random(0)
    edges = [*LATENCY_BUCKETS, 0.0, 1e-7, 3.0]  # exactly on a bucket bound, below, above all
    for k in range(400):
        endpoint = rng.choice(["decide", "batch"])
        scenario, version = rng.choice(["merge", "highway"]), rng.choice(["v1", "v12"])
        n = 1 if endpoint == "decide" else rng.randint(1, 64)
        seconds = rng.choice(edges) if k % 3 == 0 else rng.expovariate(2e4)
        counter.labels(endpoint, scenario, version).inc(n)
        histogram.labels(scenario, version).observe(seconds)
        metrics.decisions.record(endpoint, scenario, version, n, seconds)
    want = [
        line for line in generate_latest(reference).decode().splitlines() if "_created" not in line
    ]
    got = generate_latest(metrics.registry).decode().splitlines()
    assert got[: len(want)] == want  # then the other series (errors, versions, reloads)
