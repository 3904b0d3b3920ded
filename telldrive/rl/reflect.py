"""Flagged evaluation episodes go to the teacher service's Reflective Evaluator (POST /reflect).

The trainer hands every evaluation episode (its Scenes, actions, rewards and infractions) to
``Reflector.offer``. An episode is flagged when it crashed or its max Omega reaches ``delta``
(Omega = max(1 / tau_min, beta * 1{infraction}), as the teacher computes it; the request carries
the same ``delta`` and ``beta``, so both sides agree). At most ``per_eval`` flagged episodes are
sent per evaluation, and an episode the policy already drove the same way in this run (same seed,
same actions) is not sent again: evaluation reuses its seeds, and the teacher would write the
same lessons twice.

Requests go out from one background thread with a bounded queue and a per-request timeout, so a
slow or absent teacher never blocks or stops training: what cannot be sent is counted
(``reflect_failed``, or ``reflect_skipped`` when the queue is full) and dropped.
"""

from __future__ import annotations

import math
import os
import queue
import sqlite3
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from telldrive.driving.risk import DEFAULT_BETA, omega
from telldrive.evaluation import EpisodeTrace
from telldrive.schemas import MAX_EPISODE_STEPS, ReflectRequest, ReflectResponse

COUNTERS = (
    "reflect_flagged",  # evaluation episodes flagged here (crash, or max Omega >= delta)
    "reflect_skipped",  # flagged, not sent: seen before, over the per-evaluation budget, queue full
    "reflect_sent",  # answered by the teacher (200)
    "reflect_failed",  # not answered: connection error, timeout, or an error status
    "reflect_lessons",  # lessons the teacher wrote for the episodes sent
)


def max_omega(trace: EpisodeTrace, beta: float = DEFAULT_BETA) -> float:
    values = [
        omega(math.inf if s.tau_min is None else s.tau_min, bad, beta)
        for s, bad in zip(trace.scenes, trace.infractions, strict=True)
    ]
    return max(values, default=0.0)


def is_flagged(trace: EpisodeTrace, delta: float, beta: float = DEFAULT_BETA) -> bool:
    return bool(trace.scenes) and (trace.crashed or max_omega(trace, beta) >= delta)


class Reflector:
    """Sends flagged episodes to ``{url}/reflect`` from a background thread; see the module."""

    def __init__(
        self,
        url: str,
        token: str | None = None,
        per_eval: int = 2,
        delta: float = 1.0,
        beta: float = DEFAULT_BETA,
        timeout_s: float = 10.0,
        max_queued: int = 8,
    ) -> None:
        self.url = url.rstrip("/")
        self.token = token
        self.per_eval = per_eval
        self.delta = delta
        self.beta = beta
        self.timeout_s = timeout_s
        self._queue: queue.Queue[ReflectRequest | None] = queue.Queue(max_queued)
        self._lock = threading.Lock()
        self._counts = dict.fromkeys(COUNTERS, 0)
        self._seen: set[tuple[int, tuple[str, ...]]] = set()
        self._budget = per_eval
        self._thread: threading.Thread | None = None
        self.last_error: str | None = None

    def counts(self) -> dict[str, int]:
        with self._lock:
            return dict(self._counts)

    def _count(self, key: str, n: int = 1) -> None:
        with self._lock:
            self._counts[key] += n

    def begin_evaluation(self) -> None:
        """A new evaluation: its own budget of ``per_eval`` episodes."""
        self._budget = self.per_eval

    def offer(self, trace: EpisodeTrace) -> bool:
        """Queue ``trace`` for reflection if it is flagged and within budget; never blocks."""
        if not is_flagged(trace, self.delta, self.beta):
            return False
        self._count("reflect_flagged")
        key = (trace.seed, tuple(trace.actions))
        if key in self._seen or self._budget <= 0:
            self._count("reflect_skipped")
            return False
        n = min(len(trace.scenes), MAX_EPISODE_STEPS)
        request = ReflectRequest(
            scenario=trace.scenario,  # type: ignore[arg-type]
            scenes=trace.scenes[:n],
            actions=trace.actions[:n],
            rewards=trace.rewards[:n],
            infractions=trace.infractions[:n],
            seed=trace.seed,
            beta=self.beta,
            delta=self.delta,
        )
        self._start()
        try:
            self._queue.put_nowait(request)
        except queue.Full:
            self._count("reflect_skipped")
            return False
        self._seen.add(key)
        self._budget -= 1
        return True

    def _start(self) -> None:
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="reflector", daemon=True)
            self._thread.start()

    def _run(self) -> None:
        import httpx

        headers = {"Authorization": f"Bearer {self.token}"} if self.token else {}
        with httpx.Client(timeout=self.timeout_s, headers=headers) as http:
            while True:
                request = self._queue.get()
                if request is None:
                    return
                self._send(http, request)

    def _send(self, http: Any, request: ReflectRequest) -> None:
        import httpx

        try:
            r = http.post(
                f"{self.url}/reflect",
                content=request.model_dump_json(),
                headers={"content-type": "application/json"},
            )
        except httpx.HTTPError as exc:
            self.last_error = f"{type(exc).__name__}: {exc}"
            self._count("reflect_failed")
            return
        if r.status_code != 200:
            self.last_error = f"{r.status_code}: {r.text[:200]}"
            self._count("reflect_failed")
            return
        try:
            answer = ReflectResponse.model_validate_json(r.content)
        except ValueError as exc:
            self.last_error = f"unreadable answer: {exc}"
            self._count("reflect_failed")
            return
        self._count("reflect_sent")
        self._count("reflect_lessons", len(answer.lessons))

    def close(self, wait_s: float) -> None:
        """Send what is queued for at most ``wait_s`` seconds, then leave the rest."""
        if self._thread is None:
            return
        deadline = time.monotonic() + wait_s
        try:
            self._queue.put(None, timeout=wait_s)
        except queue.Full:
            return
        self._thread.join(max(0.0, deadline - time.monotonic()))


@dataclass
class LocalReflection:
    """What one evaluation's in-process reflection produced."""

    flagged: int = 0
    memory_records: int = 0
    #: (observation, corrected action name) pairs for D_T
    corrections: list[tuple[Any, str]] = field(default_factory=list)
    #: mistakes the teacher would not have made: sigma is tightened
    student_lessons: int = 0
    #: rule-parameter proposals (parameter, direction, why) for mistakes the teacher shares
    proposals: list[tuple[str, int, str]] = field(default_factory=list)


class LocalReflector:
    """The Reflective Evaluator in the trainer's process: la-ppo's default without a
    ``reflect_url``.

    Flagged evaluation episodes (the same test, budget and de-duplication as ``Reflector``) are
    queued by ``offer`` and reflected on by ``reflect`` after the evaluation:

    - the crash's risky segment enters the run's memory (``telldrive.teachers.loop``), which the
      in-process rule teacher reads from then on;
    - reflection's corrected state-action pair enters the student's teacher-labelled set D_T;
    - the lesson names the student when the teacher would have acted otherwise at the mistake
      (the KL bound sigma is tightened), and the teacher when it would have done the same (a
      rule-parameter proposal, which the trainer validates before keeping it).
    """

    def __init__(self, store: Any, expert: Any, per_eval: int = 2, delta: float = 1.0) -> None:
        self.store = store
        self.expert = expert
        self.per_eval = per_eval
        self.delta = delta
        self._pending: list[EpisodeTrace] = []
        self._seen: set[tuple[int, tuple[str, ...]]] = set()
        self._budget = per_eval

    def begin_evaluation(self) -> None:
        self._budget = self.per_eval
        self._pending.clear()

    def offer(self, trace: EpisodeTrace) -> bool:
        if not is_flagged(trace, self.delta):
            return False
        key = (trace.seed, tuple(trace.actions))
        if key in self._seen or self._budget <= 0:
            return False
        self._seen.add(key)
        self._budget -= 1
        self._pending.append(trace)
        return True

    def reflect(self, step: int, teacher: Any) -> LocalReflection:
        """Reflect on what ``offer`` queued; memory records carry ``episode=step``."""
        from telldrive.teachers.loop import propose_constraint, propose_margin, reflect_corrections
        from telldrive.teachers.predictive import PredictiveTeacher

        out = LocalReflection(flagged=len(self._pending))
        for trace in self._pending:
            records, corrections = reflect_corrections(trace, self.expert, episode=step)
            if records:
                self.store.add(records)
                out.memory_records += len(records)
            for i, action in corrections:
                out.corrections.append((trace.observations[i], action))
                # Would the teacher itself have done what the student did here?
                advice = teacher.advise_one(trace.scenes[i]) if teacher is not None else None
                if advice is not None and advice.action != trace.actions[i]:
                    out.student_lessons += 1
                elif teacher is not None and hasattr(teacher, "params"):
                    searched = (
                        isinstance(teacher, PredictiveTeacher)
                        and trace.scenario in teacher.scenarios
                    )
                    proposal = (
                        propose_margin(trace, teacher)
                        if searched
                        else propose_constraint(trace, teacher.params)
                    )
                    if proposal is not None:
                        out.proposals.append(proposal)
        self._pending.clear()
        return out

    def snapshot(self, directory: Path, name: str) -> str:
        """A consistent copy of the memory as ``directory/name`` (SQLite's backup API, hit
        counts flushed first); returns ``name``."""
        directory.mkdir(parents=True, exist_ok=True)
        self.store.flush_hits()
        tmp = directory / (name + ".tmp")
        src = sqlite3.connect(self.store.config.db_path)
        dst = sqlite3.connect(tmp)
        try:
            src.backup(dst)
        finally:
            dst.close()
            src.close()
        os.replace(tmp, directory / name)
        return name


@dataclass
class HindsightRound:
    """What one hindsight round (``TrainConfig.hindsight_every``) found."""

    episodes: int = 0
    crashes: int = 0
    #: (observation at the decisive step, the action after which an arrival was still found)
    corrections: list[tuple[Any, str]] = field(default_factory=list)
    nodes: int = 0  # simulated decisions of the replays that found a correction


def hindsight_corrections(
    scenario: str, env_config: dict[str, Any], traces: list[EpisodeTrace], nodes: int
) -> HindsightRound:
    """Reflection's Delta Policy, verified by replay, for the crashed episodes of ``traces``.

    Each crash is replayed from its seed and actions; ``point_of_no_return`` finds the last step
    from which an arrival without a crash was still found, and the action that keeps it in
    reach there. Its pair (the observation the policy saw at that step, that action) is the
    correction. Timeouts are left out: their decisive step lies far from the end, and finding it
    costs many times a crash's replay (``bench/results/learning-plateau.md``, section 7)."""
    from telldrive.teachers.hindsight import point_of_no_return

    out = HindsightRound(episodes=len(traces))
    for trace in traces:
        if not trace.crashed:
            continue
        out.crashes += 1
        fix = point_of_no_return(
            scenario, env_config, trace.seed, trace.actions, nodes=nodes, per_search=min(nodes, 100)
        )
        if fix is None:
            continue
        out.nodes += fix.nodes
        out.corrections.append((trace.observations[fix.step], fix.action))
    return out
