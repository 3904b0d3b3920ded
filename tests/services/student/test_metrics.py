"""The speed layer's decision collector exports what the reference, prometheus_client's own
Counter and Histogram, exports."""

from __future__ import annotations

import random

from prometheus_client import generate_latest

from services.student.fast.collector import DecisionStats
from services.student.metrics import LATENCY_BUCKETS, DecisionSeries, StudentMetrics


def test_decision_stats_export_what_counter_and_histogram_export() -> None:
    reference, fast = StudentMetrics(fast=False), StudentMetrics(fast=True)
    assert isinstance(reference.decisions, DecisionSeries)
    assert isinstance(fast.decisions, DecisionStats)
    rng = random.Random(0)
    edges = [*LATENCY_BUCKETS, 0.0, 1e-7, 3.0]  # exactly on a bucket bound, below, above all
    for k in range(400):
        endpoint = rng.choice(["decide", "batch"])
        scenario, version = rng.choice(["merge", "highway"]), rng.choice(["v1", "v12"])
        n = 1 if endpoint == "decide" else rng.randint(1, 64)
        seconds = rng.choice(edges) if k % 3 == 0 else rng.expovariate(2e4)
        for metrics in (reference, fast):
            metrics.decisions.record(endpoint, scenario, version, n, seconds)
    reference.errors.labels("shape").inc()
    fast.errors.labels("shape").inc()
    want = [
        line
        for line in generate_latest(reference.registry).decode().splitlines()
        if "_created" not in line
    ]
    got = [
        line
        for line in generate_latest(fast.registry).decode().splitlines()
        if "_created" not in line  # the other series (errors, ...) are Counters on both sides
    ]
    assert any(line.startswith("telldrive_student_decide_seconds_bucket") for line in got)
    assert got == want
