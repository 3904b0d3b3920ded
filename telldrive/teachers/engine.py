"""The Decision Engine (Algorithm 1): risks, retrieval, prompt, CoT through a backend, decision.

With the ``rule`` backend the expert teacher answers directly (the offline default); with
``predictive`` the model-predictive expert does (``telldrive.teachers.predictive``: its
searches run one at a time in a worker thread, so the service keeps answering). With
``openai`` every scene goes: prompt (TTCP risks from the Scene, the 3 most similar memories as
few-shots, the active lessons) -> cache -> LLM -> parser -> one repair request -> rule fallback.
Whatever goes wrong, a scene ends with an Advice over its available actions.

The engine knows nothing of HTTP: the teacher service (``services/teacher``) serves it, a
trainer or an experiment holds one in-process; ``open_engine`` builds it with its clients.
"""

from __future__ import annotations

import asyncio
import json
import logging
import time
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from dataclasses import dataclass
from typing import Any

import httpx

from telldrive.driving.scene import scene_features
from telldrive.memory_client import AsyncMemoryClient, MemoryServiceError
from telldrive.schemas import (
    Advice,
    LessonPublic,
    MemoryPublic,
    ScenarioName,
    Scene,
    SearchHit,
    SearchRequest,
)
from telldrive.teachers.backends import BackendError, FallbackCause, Message, OpenAIBackend
from telldrive.teachers.cache import AdviceCache, scene_key
from telldrive.teachers.config import EngineConfig
from telldrive.teachers.metrics import EngineMetrics, NullMetrics
from telldrive.teachers.params import DEFAULT_PARAMS, InvalidLesson, parse_param_lesson
from telldrive.teachers.parse import Decision, parse_decision
from telldrive.teachers.prompt import build_messages, load_templates, repair_message
from telldrive.teachers.rule import MEMORY_K, MEMORY_SIMILARITY, RuleTeacher

log = logging.getLogger("telldrive.teacher")

#: predictive models kept (one per scenario and rule-parameter set; the least recently used
#: is dropped first): lessons change the parameters over a service's life
PREDICTIVE_MODELS = 8


@dataclass
class _Lessons:
    at: float
    items: list[LessonPublic]


class TeacherEngine:
    def __init__(
        self,
        config: EngineConfig,
        metrics: EngineMetrics | None = None,
        memory: AsyncMemoryClient | None = None,
        llm: OpenAIBackend | None = None,
    ) -> None:
        self.config = config
        self.metrics: EngineMetrics = NullMetrics() if metrics is None else metrics
        self.memory = memory
        self.llm = llm
        self.templates = load_templates(config.prompt_version)
        self.rule = RuleTeacher()
        self.cache = AdviceCache(config.cache_size)
        self._lessons: dict[ScenarioName, _Lessons] = {}
        self._rules: dict[ScenarioName, tuple[Any, RuleTeacher]] = {}
        self._predictive: dict[str, Any] = {}  # by scenario and parameters (JSON), LRU
        self._search_pool: Any = None

    @property
    def prompt_version(self) -> str:
        return self.templates.version

    # -- retrieval ---------------------------------------------------------------------

    async def lessons(self, scenario: ScenarioName) -> list[LessonPublic]:
        """Active lessons of a scenario, cached for ``lessons_ttl_s``."""
        if self.memory is None:
            return []
        cached = self._lessons.get(scenario)
        now = time.monotonic()
        if cached is not None and now - cached.at < self.config.lessons_ttl_s:
            return cached.items
        try:
            items = await self.memory.lessons(scenario=scenario, active=True)
        except MemoryServiceError as exc:
            self.metrics.retrieval_errors.inc()
            log.warning("lessons unavailable: %s", exc)
            return cached.items if cached is not None else []
        self._lessons[scenario] = _Lessons(now, items)
        return items

    def forget_lessons(self, scenario: ScenarioName) -> None:
        """After a reflection: the next prompt reads the new lessons."""
        self._lessons.pop(scenario, None)
        self.cache.clear()

    async def memories(self, scene: Scene) -> list[MemoryPublic]:
        if self.memory is None or self.config.k_memories == 0:
            return []
        try:
            # By z, not by scene: MemoryClient drops null fields (Conflict.conflict) of a Scene.
            z = scene_features(scene).tolist()
            request = SearchRequest(scenario=scene.scenario, z=z, k=self.config.k_memories)
            found = await self.memory.search(request)
        except MemoryServiceError as exc:
            self.metrics.retrieval_errors.inc()
            log.warning("memory search failed: %s", exc)
            return []
        return [h.memory for h in found.hits]

    async def messages(self, scene: Scene) -> list[Message]:
        """The full prompt P_t for a scene."""
        t0 = time.perf_counter()
        memories, lessons = await asyncio.gather(self.memories(scene), self.lessons(scene.scenario))
        messages = build_messages(self.templates, scene, memories, lessons)
        self.metrics.prompt_seconds.observe(time.perf_counter() - t0)
        return messages

    # -- advice ------------------------------------------------------------------------

    async def advise(self, scenes: list[Scene]) -> list[Advice]:
        return list(await asyncio.gather(*(self.advise_one(s) for s in scenes)))

    async def advise_one(self, scene: Scene) -> Advice:
        t0 = time.perf_counter()
        if self.llm is None:
            if self.config.retrieve_for_rule:
                await self.messages(scene)
            advice = await self._advise_rule(scene)
        else:
            advice = await self._advise_llm(scene, self.llm, t0)
        advice = advice.model_copy(update={"latency_ms": (time.perf_counter() - t0) * 1000.0})
        self.metrics.advice.labels(source=advice.source).inc()
        self.metrics.advise_seconds.observe(advice.latency_ms / 1000.0)
        return advice

    async def recall(self, scene: Scene) -> list[SearchHit]:
        """Past scenes similar enough for the rule teacher to learn from (``MEMORY_SIMILARITY``)."""
        if self.memory is None:
            return []
        try:
            request = SearchRequest(
                scenario=scene.scenario,
                z=scene_features(scene).tolist(),
                k=MEMORY_K,
                min_similarity=MEMORY_SIMILARITY,
            )
            found = await self.memory.search(request)
        except MemoryServiceError as exc:
            self.metrics.retrieval_errors.inc()
            log.warning("memory search failed, the rule teacher advises without memory: %s", exc)
            return []
        return list(found.hits)

    def rule_for(self, scenario: ScenarioName, lessons: list[LessonPublic]) -> RuleTeacher:
        """The rule teacher with the parameters that a scenario's constraint lessons set (in
        lesson order: a later lesson of the same parameter wins)."""
        key = (scenario, tuple((x.id, x.updated_at) for x in lessons))
        cached = self._rules.get(scenario)
        if cached is not None and cached[0] == key:
            return cached[1]
        params, texts = DEFAULT_PARAMS, []
        for x in lessons:
            if x.kind != "constraint":
                continue
            try:
                change = parse_param_lesson(scenario, x.text)
                if change is not None:
                    params = change.apply(params)
                    texts.append(f"lesson #{x.id}: {x.text}")
            except InvalidLesson as exc:
                self.metrics.lessons_refused.inc()
                log.warning("lesson #%s skipped: %s", x.id, exc)
        teacher = RuleTeacher(params=params, lessons=texts)
        self._rules[scenario] = (key, teacher)
        return teacher

    async def _advise_rule(self, scene: Scene) -> Advice:
        if self.memory is None or not self.config.rule_memory:
            if self.config.backend == "predictive":
                return await self._advise_predictive(scene, self.rule, None)
            return self.rule.advise_one(scene)
        hits, lessons = await asyncio.gather(self.recall(scene), self.lessons(scene.scenario))
        rule = self.rule_for(scene.scenario, lessons)
        if self.config.backend == "predictive":
            return await self._advise_predictive(scene, rule, hits)
        return rule.advise_one(scene, recalled=hits)

    async def _advise_predictive(
        self, scene: Scene, rule: RuleTeacher, hits: list[SearchHit] | None
    ) -> Advice:
        """The predictive expert with the rule teacher's parameters and lessons (its margin is
        ``predict_margin_m``) and the recalled scenes, in the engine's one search thread."""
        from concurrent.futures import ThreadPoolExecutor

        from telldrive.teachers.predictive import PredictiveTeacher

        key = json.dumps([scene.scenario, rule.params.model_dump(mode="json")], sort_keys=True)
        teacher = self._predictive.pop(key, None)
        if teacher is None or teacher.fallback is not rule:
            # one model per scenario and parameter set, in the traffic it advises in
            teacher = PredictiveTeacher(
                fallback=rule,
                params=rule.params,
                env_config=self.config.env_config.get(scene.scenario),
            )
        self._predictive[key] = teacher  # the most recently used last
        while len(self._predictive) > PREDICTIVE_MODELS:
            self._predictive.pop(next(iter(self._predictive)))
        if self._search_pool is None:
            self._search_pool = ThreadPoolExecutor(1, thread_name_prefix="predictive")
        loop = asyncio.get_running_loop()
        return await loop.run_in_executor(self._search_pool, teacher.advise_one, scene, hits)

    def close(self) -> None:
        """Stop the predictive backend's search thread, if it ever ran."""
        if self._search_pool is not None:
            self._search_pool.shutdown(wait=False, cancel_futures=True)

    async def _advise_llm(self, scene: Scene, llm: OpenAIBackend, t0: float) -> Advice:
        messages = await self.messages(scene)
        key = scene_key(
            scene,
            self.prompt_version,
            self.config.openai_model,
            self.config.cache_quantum,
            extra=messages[-1]["content"].split("## Lessons and constraints")[-1],
        )
        if (hit := self.cache.get(key)) is not None:
            return hit.model_copy(update={"source": "cache"})
        prompt = "\n".join(m["content"] for m in messages)
        try:
            reply = await llm.chat(messages)
            decision = parse_decision(reply, scene.available_actions, prompt)
            if not isinstance(decision, Decision):
                self.metrics.parse_stage.labels(stage="repair").inc()
                retry = [*messages, {"role": "assistant", "content": reply}]
                retry.append(repair_message(self.templates, scene, decision.reason))
                repaired = await llm.chat(retry)
                # an echo of the prompt or of the repair request is no decision (the same
                # invalid reply again is unparseable, not an echo)
                sent = "\n".join([prompt, retry[-1]["content"]])
                second = parse_decision(repaired, scene.available_actions, sent)
                if not isinstance(second, Decision):
                    raise BackendError(
                        "echo" if second.echo else "unparseable",
                        f"{decision.reason}; after repair: {second.reason}",
                    )
                decision, reply = second, f"{reply}\n\n[repair] {repaired}"
        except BackendError as exc:
            return self.fallback(scene, exc.cause, exc.message)
        self.metrics.parse_stage.labels(stage=decision.stage).inc()
        advice = Advice(
            action=decision.action,
            probabilities=decision.probabilities,
            reasoning=reply.strip(),
            source="llm",
            latency_ms=(time.perf_counter() - t0) * 1000.0,
            prompt_version=self.prompt_version,
        )
        self.cache.put(key, advice)
        return advice

    def fallback(self, scene: Scene, cause: FallbackCause, message: str) -> Advice:
        """The rule teacher's advice, marked as a fallback with its cause."""
        self.metrics.fallbacks.labels(cause=cause).inc()
        advice = self.rule.advise_one(scene)
        return advice.model_copy(
            update={
                "source": "fallback",
                "detail": f"{cause}: {message}"[:2000],
                "prompt_version": self.prompt_version,
            }
        )


@asynccontextmanager
async def open_engine(
    config: EngineConfig,
    metrics: EngineMetrics | None = None,
    llm_transport: httpx.AsyncBaseTransport | None = None,
) -> AsyncIterator[TeacherEngine]:
    """The engine with its clients (memory service, LLM), closed on exit."""
    memory = None
    if config.memory_url:
        token = config.memory_token
        memory = AsyncMemoryClient(
            config.memory_url,
            token.get_secret_value() if token else None,
            timeout=config.memory_timeout_s,
        )
    llm = OpenAIBackend(config, llm_transport, metrics) if config.backend == "openai" else None
    try:
        engine = TeacherEngine(config, metrics, memory, llm)
        try:
            if llm is None:
                engine.metrics.backend_ready.set(1)  # the offline experts always answer
            yield engine
        finally:
            engine.close()
    finally:
        if llm is not None:
            await llm.aclose()
        if memory is not None:
            await memory.aclose()
