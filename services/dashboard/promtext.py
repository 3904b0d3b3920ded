"""Prometheus text → the few numbers the dashboard shows (counters, gauges, histograms)."""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field

from prometheus_client.parser import text_string_to_metric_families

Labels = tuple[tuple[str, str], ...]


@dataclass
class Samples:
    """Every sample of one exposition: ``(sample name, sorted labels) -> value``."""

    values: dict[tuple[str, Labels], float] = field(default_factory=dict)

    @classmethod
    def parse(cls, text: str) -> Samples:
        out = cls()
        for family in text_string_to_metric_families(text):
            for s in family.samples:
                out.values[(s.name, tuple(sorted(s.labels.items())))] = float(s.value)
        return out

    def select(self, name: str) -> Iterable[tuple[dict[str, str], float]]:
        for (n, labels), v in self.values.items():
            if n == name:
                yield dict(labels), v

    def total(self, name: str) -> float:
        return sum(v for _, v in self.select(name))

    def by(self, name: str, label: str) -> dict[str, float]:
        """Sum of a metric's samples grouped by one label."""
        out: dict[str, float] = {}
        for labels, v in self.select(name):
            key = labels.get(label, "")
            out[key] = out.get(key, 0.0) + v
        return out

    def histogram(self, name: str, **match: str) -> Histogram:
        """A histogram summed over all label sets (those matching ``match``)."""
        buckets: dict[float, float] = {}
        for labels, v in self.select(f"{name}_bucket"):
            if any(labels.get(k) != want for k, want in match.items()):
                continue
            le = float(labels["le"])
            buckets[le] = buckets.get(le, 0.0) + v
        count = sum(
            v
            for labels, v in self.select(f"{name}_count")
            if all(labels.get(k) == want for k, want in match.items())
        )
        total = sum(
            v
            for labels, v in self.select(f"{name}_sum")
            if all(labels.get(k) == want for k, want in match.items())
        )
        return Histogram(tuple(sorted(buckets.items())), count, total)


@dataclass(frozen=True)
class Histogram:
    """Cumulative buckets ``(upper bound, count)`` sorted by bound, with count and sum."""

    buckets: tuple[tuple[float, float], ...] = ()
    count: float = 0.0
    sum: float = 0.0

    def minus(self, earlier: Histogram | None) -> Histogram:
        """The observations since ``earlier``; all of them after a restart (counts went down)."""
        if earlier is None or self.count < earlier.count:
            return self
        before: Mapping[float, float] = dict(earlier.buckets)
        return Histogram(
            tuple((le, c - before.get(le, 0.0)) for le, c in self.buckets),
            self.count - earlier.count,
            self.sum - earlier.sum,
        )

    def quantile(self, q: float) -> float | None:
        """Like PromQL's histogram_quantile: linear within the bucket; None without data."""
        if not self.buckets or self.count <= 0:
            return None
        rank = q * self.buckets[-1][1]
        if rank <= 0:
            return None
        lower_bound, lower_count = 0.0, 0.0
        for le, c in self.buckets:
            if c >= rank:
                if math.isinf(le):
                    return lower_bound  # beyond the last finite bucket: its bound
                if c == lower_count:
                    return le
                return lower_bound + (le - lower_bound) * (rank - lower_count) / (c - lower_count)
            lower_bound, lower_count = le, c
        return lower_bound

    def mean(self) -> float | None:
        return self.sum / self.count if self.count > 0 else None
