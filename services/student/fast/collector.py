"""The decision series of the student's metrics, kept by a hand-written collector.

``DecisionStats`` exports the request counter and the server-time histogram exactly as
prometheus_client's ``Counter`` and ``Histogram`` would (names, labels, cumulative buckets,
``_count``, ``_sum``; no ``_created`` series), for a fraction of their cost per decision: those
take a lock per value and run a dozen Python calls per observation, which cost more than the
forward pass of a small network (bench/decide_latency.py). Decisions and scrapes both run on the
event loop, so plain Python numbers suffice; with the GIL a concurrent reader could at worst see
one decision counted in one series and not yet in the other. The reference is ``DecisionSeries``
(services/student/metrics.py), the same two series as prometheus_client objects; tests check
that both export the same text.
"""

from __future__ import annotations

import bisect
from collections.abc import Iterator

from prometheus_client.core import CounterMetricFamily, HistogramMetricFamily, Metric
from prometheus_client.registry import Collector
from prometheus_client.utils import floatToGoString


class DecisionStats(Collector):
    """``telldrive_student_decisions_total{endpoint, scenario, version}`` and the histogram
    ``telldrive_student_decide_seconds{scenario, version}``."""

    def __init__(
        self, counter: tuple[str, str], histogram: tuple[str, str], buckets: tuple[float, ...]
    ) -> None:
        """``counter`` and ``histogram``: (name, help) of each series."""
        self.counter, self.histogram = counter, histogram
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
        yield CounterMetricFamily(*self.counter, labels=["endpoint", "scenario", "version"])
        yield HistogramMetricFamily(*self.histogram, labels=["scenario", "version"])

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
