"""Prometheus metrics of one app instance (own registry: several apps can live in one process)."""

from __future__ import annotations

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram

from services.teacher.shared import LATENCY_BUCKETS, SharedAdvice


class TeacherMetrics:
    def __init__(self) -> None:
        self.registry = r = CollectorRegistry()
        self.advice = Counter(
            "telldrive_teacher_advice", "advices given, by source", ["source"], registry=r
        )
        self.fallbacks = Counter(
            "telldrive_teacher_fallbacks",
            "advices that fell back to the rule teacher, by cause",
            ["cause"],
            registry=r,
        )
        self.backend_ready = Gauge(
            "telldrive_teacher_backend_ready",
            "1 while the backend answers (rule: always; an LLM endpoint: its last call or "
            "probe succeeded); 0 while it fails or before it was reached",
            registry=r,
        )
        self.backend_errors = Counter(
            "telldrive_teacher_backend_errors",
            "LLM calls (after their retries) and probes that failed, by cause",
            ["cause"],
            registry=r,
        )
        self.backend_state_changes = Counter(
            "telldrive_teacher_backend_state_changes",
            "changes of the LLM endpoint's state, by the new state (ok, failing)",
            ["state"],
            registry=r,
        )
        self.parse_stage = Counter(
            "telldrive_teacher_parse_stage",
            "LLM replies decoded, by parser stage (json, delimiter, name, repair)",
            ["stage"],
            registry=r,
        )
        self.advise_seconds = Histogram(
            "telldrive_teacher_advise_seconds",
            "time to advise on one scene",
            buckets=LATENCY_BUCKETS,
            registry=r,
        )
        self.prompt_seconds = Histogram(
            "telldrive_teacher_prompt_seconds",
            "prompt building including retrieval",
            buckets=LATENCY_BUCKETS,
            registry=r,
        )
        self.retrieval_errors = Counter(
            "telldrive_teacher_retrieval_errors",
            "memory service lookups that failed (the prompt, or the rule teacher, went without "
            "them)",
            registry=r,
        )
        self.lessons_refused = Counter(
            "telldrive_teacher_lessons_refused",
            "stored constraint lessons whose rule-parameter change did not validate (skipped)",
            registry=r,
        )
        # Read from Redis at scrape time (with redis_url): the advice of every process.
        self.shared = SharedAdvice()
        r.register(self.shared)
        self.reflections = Counter(
            "telldrive_teacher_reflections",
            "episodes reviewed, by outcome (flagged, clean)",
            ["outcome"],
            registry=r,
        )
        self.queue = Counter(
            "telldrive_teacher_queue_entries",
            "queue entries handled, by outcome (answered, duplicate, reclaimed, dead_letter, "
            "invalid)",
            ["outcome"],
            registry=r,
        )
        # Read from Redis at scrape time (with redis_url): every consumer, in any process.
        self.group_entries = Gauge(
            "telldrive_teacher_queue_group_entries",
            "queue entries handled by all consumers of the group (any process), by outcome",
            ["outcome"],
            registry=r,
        )
        self.group_pending = Gauge(
            "telldrive_teacher_queue_group_pending",
            "queue entries read by a consumer and not acknowledged yet",
            registry=r,
        )
