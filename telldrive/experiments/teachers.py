"""The experiment's teacher in-process: the rule expert, or the LLM Decision Engine.

``backend: openai`` runs the Decision Engine (``telldrive.teachers.engine``: prompt with TTCP,
optional memories, chain of thought, parsing with repair, rule fallback) inside the cell's
process, on its own asyncio loop in a thread; it is the DiLu-style LLM driver for
``teacher-only`` and the LLM teacher that guides ``la-ppo``."""

from __future__ import annotations

import asyncio
import os
import threading
from collections import Counter
from collections.abc import Coroutine
from typing import Any, TypeVar

from telldrive.experiments.config import ExperimentConfigError, TeacherConfig
from telldrive.schemas import Advice, Scene
from telldrive.teachers import RuleTeacher, Teacher
from telldrive.teachers.config import EngineConfig
from telldrive.teachers.engine import open_engine

T = TypeVar("T")


def api_key(tc: TeacherConfig) -> str | None:
    if tc.api_key_env is None:
        return None
    key = os.environ.get(tc.api_key_env)
    if not key:
        raise ExperimentConfigError(
            "teacher.api_key_env", f"the environment variable {tc.api_key_env} is not set"
        )
    return key


def preflight(tc: TeacherConfig, timeout_s: float = 5.0) -> None:
    """Before any cell runs: the key is set and ``base_url`` answers (GET /models)."""
    if tc.backend != "openai":
        return
    key = api_key(tc)
    if not tc.check:
        return
    import httpx

    url = f"{str(tc.base_url).rstrip('/')}/models"
    headers = {"Authorization": f"Bearer {key}"} if key else {}
    try:
        response = httpx.get(url, headers=headers, timeout=timeout_s)
    except httpx.HTTPError as exc:
        raise ExperimentConfigError(
            "teacher.base_url", f"cannot reach {url}: {type(exc).__name__}: {exc}"
        ) from None
    if response.status_code in (401, 403):
        raise ExperimentConfigError(
            "teacher.api_key_env", f"{url} refused the key ({response.status_code})"
        )


class LLMTeacher:
    """A synchronous Teacher over the teacher service's engine with an OpenAI-compatible LLM."""

    name = "llm"

    def __init__(self, tc: TeacherConfig) -> None:
        key = api_key(tc)
        chosen = {
            name: value
            for name, value in (
                ("prompt_version", tc.prompt_version),
                ("max_tokens", tc.max_tokens),
            )
            if value is not None
        }
        # The other engine options as the teacher service would read them (TELLDRIVE_TEACHER_*).
        config = EngineConfig.from_env(
            backend="openai",
            openai_base_url=str(tc.base_url),
            openai_model=str(tc.model),
            openai_api_key=key,
            temperature=tc.temperature,
            timeout_s=tc.timeout_s,
            max_retries=tc.max_retries,
            memory_url=tc.memory_url,
            **chosen,
        )
        self.sources: Counter[str] = Counter()
        self.fallbacks: Counter[str] = Counter()
        self.actions: Counter[str] = Counter()
        self._loop = asyncio.new_event_loop()
        self._thread = threading.Thread(target=self._loop.run_forever, daemon=True)
        self._thread.start()
        self._context = open_engine(config)
        self.engine = self._run(self._context.__aenter__())

    def _run(self, coro: Coroutine[Any, Any, T]) -> T:
        return asyncio.run_coroutine_threadsafe(coro, self._loop).result()

    def advise(self, scenes: list[Scene]) -> list[Advice | None]:
        advices = self._run(self.engine.advise(scenes))
        for a in advices:
            self.sources[a.source] += 1
            self.actions[a.action] += 1
            if a.source == "fallback" and a.detail:
                self.fallbacks[a.detail.split(":", 1)[0]] += 1
        return list(advices)

    def stats(self) -> dict[str, Any]:
        return {
            "sources": dict(self.sources),
            "fallbacks": dict(self.fallbacks),
            "actions": dict(self.actions),  # every advice's, the fallbacks' too
        }

    def close(self) -> None:
        try:
            self._run(self._context.__aexit__(None, None, None))
        finally:
            self._loop.call_soon_threadsafe(self._loop.stop)
            self._thread.join(timeout=5)


def make_teacher(tc: TeacherConfig) -> Teacher:
    return LLMTeacher(tc) if tc.backend == "openai" else RuleTeacher()
