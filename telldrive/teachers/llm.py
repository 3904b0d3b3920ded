"""The LLM teacher in-process: the Decision Engine with an OpenAI-compatible backend, no service.

``telldrive train --teacher llm``, ``telldrive eval --policy llm`` and ``telldrive scene
--teacher llm`` use it. It is the same engine the teacher service runs (prompt with TTCP,
heuristics and, with a memory service, few-shot memories and lessons; chain of thought; the
parse chain with one repair; the rule teacher as fallback), on an event loop of its own in a
background thread, so that it serves the synchronous ``Teacher`` protocol without Redis.

Configuration: base URL and model from the arguments or ``TELLDRIVE_LLM_BASE_URL`` /
``TELLDRIVE_LLM_MODEL``; the API key only from the environment (``TELLDRIVE_LLM_API_KEY``, else
``OPENAI_API_KEY``), so that it never lands in a config.json, a checkpoint, a log or metrics.
``check()`` probes the endpoint (``GET {base_url}/models``) and raises ``LLMUnreachable`` with
the URL and the cause; the commands call it before the first episode.
"""

from __future__ import annotations

import asyncio
import concurrent.futures as cf
import logging
import os
import threading
import time
from collections import Counter
from collections.abc import Sequence
from typing import Any

from pydantic import SecretStr

from telldrive.schemas import Advice, Scene
from telldrive.teachers.config import EngineConfig, prompt_versions
from telldrive.teachers.metrics import NullMetrics

__all__ = [
    "API_KEY_ENV",
    "BASE_URL_ENV",
    "MODEL_ENV",
    "CountingMetrics",
    "LLMConfigError",
    "LLMTeacher",
    "LLMUnreachable",
    "llm_config",
]

BASE_URL_ENV = "TELLDRIVE_LLM_BASE_URL"
MODEL_ENV = "TELLDRIVE_LLM_MODEL"
#: the prompt version (teachers/prompts/<version>): v1, or small for models of a few 100M
PROMPT_ENV = "TELLDRIVE_LLM_PROMPT"
#: numeric engine settings from the environment: variable -> (field, type, lowest value). A
#: local server that answers one request at a time wants CONCURRENCY 1 and a longer TIMEOUT_S.
NUMBER_ENV: dict[str, tuple[str, type, float]] = {
    "TELLDRIVE_LLM_MAX_TOKENS": ("max_tokens", int, 16),
    "TELLDRIVE_LLM_TIMEOUT_S": ("timeout_s", float, 0.1),
    "TELLDRIVE_LLM_CONCURRENCY": ("max_concurrency", int, 1),
}
API_KEY_ENV = ("TELLDRIVE_LLM_API_KEY", "OPENAI_API_KEY")
DEFAULT_BASE_URL = "https://api.openai.com/v1"
DEFAULT_MODEL = "gpt-4o-mini"


class LLMUnreachable(RuntimeError):
    """The endpoint does not answer; the message names the URL and the cause."""


class LLMConfigError(ValueError):
    """A bad setting in the environment; the message names the variable."""


def api_key() -> SecretStr | None:
    for name in API_KEY_ENV:
        if os.environ.get(name):
            return SecretStr(os.environ[name])
    return None


def run_settings(base_url: str | None, model: str | None) -> dict[str, Any]:
    """The LLM endpoint a training run records in its TrainConfig, resolved from the
    environment as ``llm_config`` does (never the key); ``LLMConfigError`` for a bad one."""
    c = llm_config(base_url, model)
    return {
        "llm_base_url": c.openai_base_url,
        "llm_model": c.openai_model,
        "llm_prompt": c.prompt_version,
        "llm_max_tokens": c.max_tokens,
    }


def llm_config(
    base_url: str | None = None, model: str | None = None, **overrides: Any
) -> EngineConfig:
    """The engine config of the in-process LLM teacher (the key from the environment only)."""
    from telldrive.teachers.prompt import PromptError, load_templates

    from_env: dict[str, Any] = {}
    if version := os.environ.get(PROMPT_ENV):
        try:
            load_templates(version)
        except PromptError as exc:
            known = ", ".join(prompt_versions())
            raise LLMConfigError(f"{PROMPT_ENV}: {exc} (known: {known})") from None
        from_env["prompt_version"] = version
    for name, (field, kind, low) in NUMBER_ENV.items():
        if (text := os.environ.get(name)) is None or not text.strip():
            continue
        try:
            value = kind(text)
        except ValueError:
            value = None
        if value is None or not value >= low:
            what = "an integer" if kind is int else "a number"
            raise LLMConfigError(f"{name}: expected {what} >= {low}, got {text!r}")
        from_env[field] = value
    overrides = {**from_env, **overrides}
    return EngineConfig(
        backend="openai",
        openai_base_url=(base_url or os.environ.get(BASE_URL_ENV) or DEFAULT_BASE_URL).rstrip("/"),
        openai_model=model or os.environ.get(MODEL_ENV) or DEFAULT_MODEL,
        openai_api_key=api_key(),
        **overrides,
    )


class _Counter:
    def __init__(self, into: Counter[str], name: str) -> None:
        self._into, self._name = into, name

    def labels(self, *values: Any, **labels: Any) -> _Counter:
        key = ",".join([*map(str, values), *(f"{v}" for v in labels.values())])
        return _Counter(self._into, f"{self._name}:{key}")

    def inc(self, amount: float = 1) -> None:
        self._into[self._name] += int(amount)


class CountingMetrics(NullMetrics):
    """In-process counts of what the engine did: advice by source, fallbacks by cause, parse
    stages (``counts``, e.g. ``{"advice:llm": 5, "fallback:timeout": 1, "stage:json": 4}``)."""

    def __init__(self) -> None:
        super().__init__()
        self.counts: Counter[str] = Counter()
        self.advice = _Counter(self.counts, "advice")  # type: ignore[assignment]
        self.fallbacks = _Counter(self.counts, "fallback")  # type: ignore[assignment]
        self.parse_stage = _Counter(self.counts, "stage")  # type: ignore[assignment]
        self.backend_errors = _Counter(self.counts, "backend_error")  # type: ignore[assignment]

    def summary(self) -> dict[str, int]:
        return dict(sorted(self.counts.items()))

    def describe(self) -> str:
        """One line: advice by source, fallbacks by cause, parser stages."""
        parts = []
        for prefix, title in (("advice", "advice"), ("fallback", "fallbacks"), ("stage", "stages")):
            items = [
                (k.split(":", 1)[1], n)
                for k, n in self.counts.items()
                if k.startswith(prefix + ":")
            ]
            if items:
                parts.append(f"{title} " + ", ".join(f"{k} {n}" for k, n in sorted(items)))
        return "; ".join(parts) or "no advice yet"


class LLMTeacher:
    """A synchronous Teacher backed by the async engine on its own loop thread.

    ``deadline_s``: ``advise`` returns by then, with None for the scenes not answered yet (the
    trainer masks those states out), as the remote teacher does."""

    name = "llm"

    def __init__(self, config: EngineConfig, deadline_s: float | None = None) -> None:
        from telldrive.teachers.engine import open_engine

        self.config = config
        self.deadline_s = deadline_s
        self.metrics = CountingMetrics()
        self._loop = asyncio.new_event_loop()
        self._thread = threading.Thread(target=self._loop.run_forever, daemon=True)
        self._thread.start()
        self._ctx = open_engine(config, self.metrics)
        self.engine = self._run(self._ctx.__aenter__())

    def _run(self, coro: Any, timeout: float | None = None) -> Any:
        return asyncio.run_coroutine_threadsafe(coro, self._loop).result(timeout)

    @property
    def url(self) -> str:
        return self.config.openai_base_url

    def check(self) -> None:
        """Probe the endpoint; ``LLMUnreachable`` with the URL and the cause if it fails."""
        from telldrive.teachers.backends import BackendError

        llm = self.engine.llm
        log = logging.getLogger("telldrive.teacher")
        quiet, log.disabled = log.disabled, True  # the failure is raised, not logged too
        try:
            state = self._run(llm.probe(force=True), timeout=self.config.probe_timeout_s + 30)
        except (BackendError, cf.TimeoutError, OSError) as exc:
            raise LLMUnreachable(f"LLM endpoint {self.url} does not answer: {exc}") from None
        finally:
            log.disabled = quiet
        if state != "ok":
            raise LLMUnreachable(
                f"LLM endpoint {self.url} does not answer: {llm.health.last_error}"
            )

    def advise(self, scenes: list[Scene]) -> Sequence[Advice | None]:
        futures = [
            asyncio.run_coroutine_threadsafe(self.engine.advise_one(s), self._loop) for s in scenes
        ]
        deadline = None if self.deadline_s is None else time.monotonic() + self.deadline_s
        out: list[Advice | None] = []
        for f in futures:
            left = None if deadline is None else max(deadline - time.monotonic(), 0.0)
            try:
                out.append(f.result(left))
            except cf.TimeoutError:
                f.cancel()
                out.append(None)
        return out

    def advise_one(self, scene: Scene) -> Advice:
        advice: Advice = self._run(self.engine.advise_one(scene))
        return advice

    def close(self) -> None:
        if self._loop.is_closed():
            return
        try:
            self._run(self._ctx.__aexit__(None, None, None), timeout=10)
        finally:
            self._loop.call_soon_threadsafe(self._loop.stop)
            self._thread.join(timeout=5)
            self._loop.close()

    def __enter__(self) -> LLMTeacher:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
