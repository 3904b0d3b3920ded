"""LLM backends: an OpenAI-compatible ``/v1/chat/completions`` client (GPT-4o-mini, vLLM, Ollama,
llama.cpp's server) with retries, and the errors the engine turns into fallbacks by cause."""

from __future__ import annotations

import asyncio
import email.utils
import random
import time
from typing import Literal

import httpx

from services.teacher.settings import Settings

FallbackCause = Literal[
    "timeout", "rate_limited", "server_error", "connection", "bad_response", "unparseable"
]
Message = dict[str, str]


class BackendError(RuntimeError):
    """The backend gave no usable reply; ``cause`` labels the fallback metric."""

    def __init__(self, cause: FallbackCause, message: str) -> None:
        super().__init__(f"{cause}: {message}")
        self.cause: FallbackCause = cause
        self.message = message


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


class OpenAIBackend:
    """Chat completions over httpx, at most ``max_concurrency`` in flight."""

    name = "openai"

    def __init__(self, settings: Settings, transport: httpx.AsyncBaseTransport | None = None):
        self.settings = settings
        headers = {}
        if settings.openai_api_key is not None:
            headers["Authorization"] = f"Bearer {settings.openai_api_key.get_secret_value()}"
        self._http = httpx.AsyncClient(
            base_url=settings.openai_base_url.rstrip("/"),
            headers=headers,
            timeout=settings.timeout_s,
            transport=transport,
        )
        self._slots = asyncio.Semaphore(settings.max_concurrency)
        self.retries = 0  # attempts beyond the first, for the metrics

    async def aclose(self) -> None:
        await self._http.aclose()

    def _backoff(self, attempt: int, retry_after: float | None) -> float:
        s = self.settings
        base = s.retry_base_s * (2**attempt)
        wait = base * (0.5 + random.random())  # full jitter around the exponential step
        if retry_after is not None:
            wait = max(wait, retry_after)
        return min(wait, s.retry_max_wait_s)

    async def chat(self, messages: list[Message]) -> str:
        s = self.settings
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
                        "bad_response", f"{response.status_code}: {response.text[:200]}"
                    )
                else:
                    return _content(response)
            if attempt < s.max_retries:
                self.retries += 1
                await asyncio.sleep(self._backoff(attempt, retry_after))
        assert last is not None
        raise last


def _content(response: httpx.Response) -> str:
    try:
        content = response.json()["choices"][0]["message"]["content"]
    except (ValueError, KeyError, IndexError, TypeError) as exc:
        raise BackendError("bad_response", f"not a chat completion: {response.text[:200]}") from exc
    if not isinstance(content, str):
        raise BackendError("bad_response", "message content is not text")
    return content
