"""What the engine counts, as a protocol: the teacher service passes its Prometheus metrics
(``services/teacher/metrics.py``), an in-process teacher gets ``NullMetrics`` (counts nothing)."""

from __future__ import annotations

from typing import Any, Protocol


class CounterLike(Protocol):
    def inc(self, amount: float = 1) -> None: ...


class GaugeLike(Protocol):
    def set(self, value: float) -> None: ...


class HistogramLike(Protocol):
    def observe(self, amount: float) -> None: ...


class LabelledCounter(Protocol):
    def labels(self, *values: Any, **labels: Any) -> CounterLike: ...


class EngineMetrics(Protocol):
    """The metrics the engine, its LLM backend and the Reflective Evaluator update."""

    @property
    def advice(self) -> LabelledCounter: ...  # by source
    @property
    def fallbacks(self) -> LabelledCounter: ...  # by cause
    @property
    def backend_ready(self) -> GaugeLike: ...
    @property
    def backend_errors(self) -> LabelledCounter: ...  # by cause
    @property
    def backend_state_changes(self) -> LabelledCounter: ...  # by state
    @property
    def parse_stage(self) -> LabelledCounter: ...  # by stage
    @property
    def advise_seconds(self) -> HistogramLike: ...
    @property
    def prompt_seconds(self) -> HistogramLike: ...
    @property
    def retrieval_errors(self) -> CounterLike: ...
    @property
    def reflections(self) -> LabelledCounter: ...  # by outcome
    @property
    def lessons_refused(self) -> CounterLike: ...


class _Nothing:
    """A counter, gauge and histogram, with or without labels, that keeps nothing."""

    def labels(self, *values: Any, **labels: Any) -> _Nothing:
        return self

    def inc(self, amount: float = 1) -> None:
        pass

    def set(self, value: float) -> None:
        pass

    def observe(self, amount: float) -> None:
        pass


class NullMetrics:
    """EngineMetrics that count nothing: the library's default, no Prometheus registry."""

    def __init__(self) -> None:
        nothing = _Nothing()
        self.advice = self.fallbacks = self.backend_errors = nothing
        self.backend_state_changes = self.parse_stage = self.reflections = nothing
        self.backend_ready = self.advise_seconds = self.prompt_seconds = nothing
        self.retrieval_errors = self.lessons_refused = nothing
