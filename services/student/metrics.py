"""Prometheus metrics of one app instance (own registry: several apps can live in one process).

The two series updated on every decision, the request counter and the server-time histogram,
are kept by ``DecisionStats``, a collector that exports them exactly as a prometheus_client
``Counter`` and ``Histogram`` would (names, labels, cumulative buckets, ``_count``, ``_sum``;
no ``_created`` series) for a fraction of their cost per decision: those take a lock per value
and run a dozen Python calls per observation, which cost more than the forward pass of a small
network (bench/decide_latency.py). Decisions and scrapes both run on the event loop, so plain
Python numbers suffice; with the GIL a concurrent reader could at worst see one decision
counted in one series and not yet in the other.
"""

from __future__ import annotations

import bisect
from collections.abc import Iterator

from prometheus_client import CollectorRegistry, Counter, Gauge
from prometheus_client.core import CounterMetricFamily, HistogramMetricFamily, Metric
from prometheus_client.registry import Collector
from prometheus_client.utils import floatToGoString

#: Server time of a decision is tens of microseconds: buckets from 10 us.
LATENCY_BUCKETS = (
    0.00001, 0.000025, 0.00005, 0.0001, 0.00025, 0.0005, 0.001, 0.0025, 0.005, 0.01, 0.05, 0.25
)  # fmt: skip

DECISIONS = "telldrive_student_decisions"
DECISIONS_HELP = "answered decision requests, by endpoint, scenario and model version"
LATENCY = "telldrive_student_decide_seconds"
LATENCY_HELP = "server time of a decision request (parse to reply), by scenario and model version"


class DecisionStats(Collector):
    """``telldrive_student_decisions_total{endpoint, scenario, version}`` and the histogram
    ``telldrive_student_decide_seconds{scenario, version}``."""

    def __init__(self, buckets: tuple[float, ...] = LATENCY_BUCKETS) -> None:
        self.bounds = sorted(buckets)
        self.les = [floatToGoString(b) for b in self.bounds] + ["+Inf"]
        self.counts: dict[tuple[str, str, str], list[float]] = {}  # [decisions]
        # per label set: observations per bucket (not cumulative), then +Inf, then the sum
        self.histograms: dict[tuple[str, str], list[float]] = {}

    def record(self, endpoint: str, scenario: str, version: str, n: int, seconds: float) -> None:
        """One request that answered ``n`` decisions in ``seconds`` of server time."""
        count = self.counts.get((endpoint, scenario, version))
        if count is None:
            count = self.counts[(endpoint, scenario, version)] = [0.0]
        count[0] += n
        hist = self.histograms.get((scenario, version))
        if hist is None:
            hist = self.histograms[(scenario, version)] = [0.0] * (len(self.bounds) + 2)
        hist[bisect.bisect_left(self.bounds, seconds)] += 1  # the first bucket with le >= s
        hist[-1] += seconds

    def describe(self) -> Iterator[Metric]:
        yield CounterMetricFamily(
            DECISIONS, DECISIONS_HELP, labels=["endpoint", "scenario", "version"]
        )
        yield HistogramMetricFamily(LATENCY, LATENCY_HELP, labels=["scenario", "version"])

    def collect(self) -> Iterator[Metric]:
        counter, histogram = self.describe()
        assert isinstance(counter, CounterMetricFamily)
        assert isinstance(histogram, HistogramMetricFamily)
        for labels, (value,) in list(self.counts.items()):
            counter.add_metric(list(labels), value)
        yield counter
        for key, hist in list(self.histograms.items()):
            cumulative, total = [], 0.0
            for le, k in zip(self.les, hist[:-1], strict=True):
                total += k
                cumulative.append((le, total))
            histogram.add_metric(list(key), cumulative, sum_value=hist[-1])
        yield histogram


class StudentMetrics:
    def __init__(self) -> None:
        self.registry = CollectorRegistry()
        self.decisions = DecisionStats()
        self.registry.register(self.decisions)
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
