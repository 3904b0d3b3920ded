"""LLM backends: an OpenAI-compatible ``/v1/chat/completions`` client (GPT-4o-mini, vLLM, Ollama,
llama.cpp's server) with retries, and the errors the engine turns into fallbacks by cause.

``EndpointHealth`` follows whether the endpoint answers: ``unknown`` until the first call or
probe, then ``ok`` or ``failing``, from every call's outcome and from ``probe`` (GET /models,
what /readyz does when nothing was heard for ``probe_interval_s``). The first failure and every
change of state are logged (WARNING, with the URL and the cause) and counted in the metrics.
"""

from __future__ import annotations

import asyncio
import email.utils
import logging
import random
import time
from typing import Literal

import httpx

from telldrive.teachers.config import EngineConfig
from telldrive.teachers.metrics import EngineMetrics

log = logging.getLogger("telldrive.teacher")

EndpointState = Literal["unknown", "ok", "failing"]
#: 4xx answers that refuse one request, not the endpoint (a 401, a 404 of a wrong URL or model
#: do say the endpoint fails for every request)
REQUEST_REFUSALS = (400, 413, 422)

FallbackCause = Literal[
    "timeout", "rate_limited", "server_error", "connection", "bad_response", "unparseable", "echo"
]
Message = dict[str, str]


class BackendError(RuntimeError):
    """The backend gave no usable reply; ``cause`` labels the fallback metric."""

    def __init__(self, cause: FallbackCause, message: str, answered: bool = False) -> None:
        super().__init__(f"{cause}: {message}")
        self.cause: FallbackCause = cause
        self.message = message
        #: the endpoint answered, and refused this one request (a 400 for a prompt too long):
        #: no sign that the endpoint fails
        self.answered = answered


def retry_after_s(value: str | None) -> float | None:
    """Retry-After as seconds (delta-seconds or an HTTP date); None if absent or unreadable."""
    if not value:
        return None
    try:
        return max(float(value), 0.0)
    except ValueError:
        pass
    try:
        when = email.utils.parsedate_to_datetime(value)
    except (TypeError, ValueError):
        return None
    return max(when.timestamp() - time.time(), 0.0)


class EndpointHealth:
    """Whether the LLM endpoint answers, from the calls' outcomes and the probes."""

    def __init__(self, url: str, metrics: EngineMetrics | None = None) -> None:
        self.url = url
        self.metrics = metrics
        self.state: EndpointState = "unknown"
        self.since = time.time()  # unix time of the last change of state
        self.heard_at: float | None = None  # monotonic time of the last outcome
        self.last_error: str | None = None
        self.failures = 0  # calls and probes that failed, in all
        self._set_gauge()

    @property
    def ok(self) -> bool:
        return self.state == "ok"

    def _set_gauge(self) -> None:
        if self.metrics is not None:
            self.metrics.backend_ready.set(1 if self.state == "ok" else 0)

    def _change(self, state: EndpointState) -> None:
        self.state, self.since = state, time.time()
        if self.metrics is not None:
            self.metrics.backend_state_changes.labels(state=state).inc()
        self._set_gauge()

    def succeeded(self) -> None:
        self.heard_at = time.monotonic()
        if self.state == "ok":
            return
        if self.state == "failing":
            log.warning(
                "LLM endpoint %s answers again (failing since %s: %s)",
                self.url,
                time.strftime("%H:%M:%S", time.localtime(self.since)),
                self.last_error,
            )
        else:
            log.info("LLM endpoint %s answers", self.url)
        self._change("ok")

    def failed(self, exc: BackendError) -> None:
        self.heard_at = time.monotonic()
        self.failures += 1
        self.last_error = str(exc)
        if self.metrics is not None:
            self.metrics.backend_errors.labels(cause=exc.cause).inc()
        if self.state == "failing":
            log.debug("LLM endpoint %s still failing: %s", self.url, exc)
            return
        log.warning(
            "LLM endpoint %s failing: %s; advice falls back to the rule teacher until it answers",
            self.url,
            exc,
        )
        self._change("failing")

    def stale(self, every_s: float) -> bool:
        return self.heard_at is None or time.monotonic() - self.heard_at >= every_s

    def describe(self) -> str:
        if self.state == "ok":
            return f"LLM endpoint {self.url} answers"
        if self.state == "failing":
            return f"LLM endpoint {self.url} failing: {self.last_error}"
        return f"LLM endpoint {self.url} not reached yet"


class OpenAIBackend:
    """Chat completions over httpx, at most ``max_concurrency`` in flight."""

    name = "openai"

    def __init__(
        self,
        config: EngineConfig,
        transport: httpx.AsyncBaseTransport | None = None,
        metrics: EngineMetrics | None = None,
    ):
        self.config = config
        self.health = EndpointHealth(config.openai_base_url.rstrip("/"), metrics)
        self._probe_lock = asyncio.Lock()
        headers = {}
        if config.openai_api_key is not None:
            headers["Authorization"] = f"Bearer {config.openai_api_key.get_secret_value()}"
        self._http = httpx.AsyncClient(
            base_url=config.openai_base_url.rstrip("/"),
            headers=headers,
            timeout=config.timeout_s,
            transport=transport,
        )
        self._slots = asyncio.Semaphore(config.max_concurrency)
        self.retries = 0  # attempts beyond the first, for the metrics

    async def aclose(self) -> None:
        await self._http.aclose()

    def _backoff(self, attempt: int, retry_after: float | None) -> float:
        s = self.config
        base = s.retry_base_s * (2**attempt)
        wait = base * (0.5 + random.random())  # full jitter around the exponential step
        if retry_after is not None:
            wait = max(wait, retry_after)
        return min(wait, s.retry_max_wait_s)

    async def probe(self, force: bool = False) -> EndpointState:
        """GET /models, unless a call or probe was heard within ``probe_interval_s``.

        The endpoint answers unless it cannot be reached, times out, answers 5xx, 429, or
        refuses the key (401, 403); a server without GET /models (404) answers too."""
        async with self._probe_lock:  # one probe at a time; the others take its outcome
            if not force and not self.health.stale(self.config.probe_interval_s):
                return self.health.state
            timeout = min(self.config.probe_timeout_s, self.config.timeout_s)
            try:
                response = await self._http.get("/models", timeout=timeout)
            except httpx.TimeoutException as exc:
                self.health.failed(BackendError("timeout", f"probe: no reply ({exc!r})"))
            except httpx.TransportError as exc:
                self.health.failed(BackendError("connection", f"{type(exc).__name__}: {exc}"))
            else:
                cause = _probe_failure(response.status_code)
                if cause is None:
                    self.health.succeeded()
                else:
                    text = f"probe: {response.status_code}: {response.text[:200]}"
                    self.health.failed(BackendError(cause, text))
            return self.health.state

    async def chat(self, messages: list[Message]) -> str:
        """One chat completion; its outcome updates ``health``."""
        try:
            reply = await self._chat(messages)
        except BackendError as exc:
            if exc.answered:
                self.health.succeeded()
            else:
                self.health.failed(exc)
            raise
        self.health.succeeded()
        return reply

    async def _chat(self, messages: list[Message]) -> str:
        s = self.config
        body = {
            "model": s.openai_model,
            "messages": messages,
            "temperature": s.temperature,
            "max_tokens": s.max_tokens,
        }
        last: BackendError | None = None
        for attempt in range(s.max_retries + 1):
            retry_after: float | None = None
            try:
                async with self._slots:
                    response = await self._http.post("/chat/completions", json=body)
            except httpx.TimeoutException as exc:
                last = BackendError("timeout", f"no reply within {s.timeout_s:g} s ({exc!r})")
            except httpx.TransportError as exc:
                last = BackendError("connection", f"{type(exc).__name__}: {exc}")
            else:
                if response.status_code == 429:
                    retry_after = retry_after_s(response.headers.get("retry-after"))
                    last = BackendError("rate_limited", f"429: {response.text[:200]}")
                elif response.status_code >= 500:
                    last = BackendError(
                        "server_error", f"{response.status_code}: {response.text[:200]}"
                    )
                elif response.status_code >= 400:
                    raise BackendError(
                        "bad_response",
                        f"{response.status_code}: {response.text[:200]}",
                        answered=response.status_code in REQUEST_REFUSALS,
                    )
                else:
                    return _content(response)
            if attempt < s.max_retries:
                self.retries += 1
                await asyncio.sleep(self._backoff(attempt, retry_after))
        assert last is not None
        raise last


def _probe_failure(code: int) -> FallbackCause | None:
    """The cause a probe's answer counts as, or None: the endpoint answers."""
    if code >= 500:
        return "server_error"
    if code == 429:
        return "rate_limited"
    if code in (401, 403):
        return "bad_response"
    return None


def _content(response: httpx.Response) -> str:
    try:
        content = response.json()["choices"][0]["message"]["content"]
    except (ValueError, KeyError, IndexError, TypeError) as exc:
        raise BackendError("bad_response", f"not a chat completion: {response.text[:200]}") from exc
    if not isinstance(content, str):
        raise BackendError("bad_response", "message content is not text")
    return content
