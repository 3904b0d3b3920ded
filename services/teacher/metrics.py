"""Prometheus metrics of one app instance."""

from __future__ import annotations

from services._http.metrics import Series
from services.teacher.shared import LATENCY_BUCKETS, SharedAdvice


class TeacherMetrics:
    def __init__(self) -> None:
        s = Series("teacher")
        self.registry = s.registry
        self.advice = s.counter("advice", "advices given, by source", "source")
        self.fallbacks = s.counter(
            "fallbacks", "advices that fell back to the rule teacher, by cause", "cause"
        )
        self.backend_ready = s.gauge(
            "backend_ready",
            "1 while the backend answers (rule: always; an LLM endpoint: its last call or "
            "probe succeeded); 0 while it fails or before it was reached",
        )
        self.backend_errors = s.counter(
            "backend_errors",
            "LLM calls (after their retries) and probes that failed, by cause",
            "cause",
        )
        self.backend_state_changes = s.counter(
            "backend_state_changes",
            "changes of the LLM endpoint's state, by the new state (ok, failing)",
            "state",
        )
        self.parse_stage = s.counter(
            "parse_stage",
            "LLM replies decoded, by parser stage (json, delimiter, name, repair)",
            "stage",
        )
        self.advise_seconds = s.histogram(
            "advise_seconds", "time to advise on one scene", LATENCY_BUCKETS
        )
        self.prompt_seconds = s.histogram(
            "prompt_seconds", "prompt building including retrieval", LATENCY_BUCKETS
        )
        self.retrieval_errors = s.counter(
            "retrieval_errors",
            "memory service lookups that failed (the prompt, or the rule teacher, went without "
            "them)",
        )
        self.lessons_refused = s.counter(
            "lessons_refused",
            "stored constraint lessons whose rule-parameter change did not validate (skipped)",
        )
        # Read from Redis at scrape time (with redis_url): the advice of every process.
        self.shared = SharedAdvice()
        self.registry.register(self.shared)
        self.reflections = s.counter(
            "reflections", "episodes reviewed, by outcome (flagged, clean)", "outcome"
        )
        self.queue = s.counter(
            "queue_entries",
            "queue entries handled, by outcome (answered, duplicate, reclaimed, dead_letter, "
            "invalid)",
            "outcome",
        )
        # Read from Redis at scrape time (with redis_url): every consumer, in any process.
        self.group_entries = s.gauge(
            "queue_group_entries",
            "queue entries handled by all consumers of the group (any process), by outcome",
            "outcome",
        )
        self.group_pending = s.gauge(
            "queue_group_pending", "queue entries read by a consumer and not acknowledged yet"
        )
