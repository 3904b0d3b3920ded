"""Test helpers: a real redis-server, uvicorn apps on free ports in threads, a fake LLM server,
and the recorded scenes."""

from __future__ import annotations

import asyncio
import contextlib
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import httpx
import uvicorn
from fastapi import FastAPI, Request
from fastapi.responses import JSONResponse

from telldrive.schemas import SCENARIOS, Scene
from telldrive.testing import RedisServer, free_port, wait_for
from tests.teachers.helpers import load_scene

__all__ = ["RedisServer", "free_port", "load_scene", "wait_for"]


def all_scenes() -> dict[str, Scene]:
    return {s: load_scene(s) for s in SCENARIOS}


class AppServer:
    """An ASGI app served by uvicorn in a background thread: real HTTP on 127.0.0.1."""

    def __init__(self, app: Any) -> None:
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        config = uvicorn.Config(app, host="127.0.0.1", port=self.port, log_level="warning")
        self.server = uvicorn.Server(config)
        self.thread = threading.Thread(target=self.server.run, daemon=True)
        self.thread.start()
        deadline = time.monotonic() + 10
        while not self.server.started:
            if time.monotonic() > deadline or not self.thread.is_alive():
                raise RuntimeError("the app did not start")
            time.sleep(0.01)

    def stop(self) -> None:
        self.server.should_exit = True
        self.thread.join(timeout=10)


@contextlib.contextmanager
def serve(app: Any) -> Iterator[AppServer]:
    server = AppServer(app)
    try:
        yield server
    finally:
        server.stop()


@dataclass
class Planned:
    """One scripted reply of the fake LLM."""

    content: str = ""
    status: int = 200
    delay_s: float = 0.0
    headers: dict[str, str] = field(default_factory=dict)


@dataclass
class FakeLLM:
    """An OpenAI-compatible /v1/chat/completions app answering from a script.

    ``script`` is consumed in order; when it is empty, ``default`` answers.
    """

    default: Planned = field(default_factory=lambda: Planned(content="Decision: slow_down"))
    script: list[Planned] = field(default_factory=list)
    requests: list[dict[str, Any]] = field(default_factory=list)
    times: list[float] = field(default_factory=list)

    def app(self) -> FastAPI:
        app = FastAPI()

        @app.post("/v1/chat/completions")
        async def chat(request: Request) -> JSONResponse:
            body = await request.json()
            self.requests.append(body)
            self.times.append(time.monotonic())
            plan = self.script.pop(0) if self.script else self.default
            if plan.delay_s:
                await asyncio.sleep(plan.delay_s)
            if plan.status != 200:
                return JSONResponse(
                    {"error": {"message": f"status {plan.status}"}},
                    status_code=plan.status,
                    headers=plan.headers,
                )
            return JSONResponse(
                {
                    "id": "chatcmpl-test",
                    "object": "chat.completion",
                    "model": body.get("model"),
                    "choices": [
                        {
                            "index": 0,
                            "message": {"role": "assistant", "content": plan.content},
                            "finish_reason": "stop",
                        }
                    ],
                    "usage": {"prompt_tokens": 1, "completion_tokens": 1, "total_tokens": 2},
                }
            )

        return app


def metric(text: str, name: str, **labels: str) -> float:
    """A sample's value in Prometheus text (0 if absent)."""
    want = name + ("{" + ",".join(f'{k}="{v}"' for k, v in labels.items()) + "}" if labels else "")
    for line in text.splitlines():
        if line.startswith(want + " "):
            return float(line.split()[-1])
    return 0.0


def get_metrics(url: str) -> str:
    return httpx.get(f"{url}/metrics", timeout=10).text


class WorkerThread:
    """Queue consumers (``services.teacher.worker``) on their own event loop in a thread."""

    def __init__(self, settings: Any, n: int = 1) -> None:
        from services.teacher.metrics import TeacherMetrics

        self.settings = settings
        self.n = n
        self.metrics = TeacherMetrics()
        self._loop = asyncio.new_event_loop()
        self._stop: asyncio.Event | None = None
        self._started = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()
        assert self._started.wait(10)

    def _run(self) -> None:
        asyncio.set_event_loop(self._loop)
        self._loop.run_until_complete(self._main())

    async def _main(self) -> None:
        from services.teacher.worker import serve

        self._stop = asyncio.Event()
        settings = self.settings.model_copy(update={"queue_workers": self.n})
        await serve(settings, self._stop, self.metrics, on_ready=lambda _: self._started.set())

    def stop(self) -> None:
        assert self._stop is not None
        self._loop.call_soon_threadsafe(self._stop.set)
        self.thread.join(timeout=10)

    def count(self, outcome: str) -> float:
        return self.metrics.queue.labels(outcome=outcome)._value.get()


@contextlib.contextmanager
def workers(settings: Any, n: int = 1) -> Iterator[WorkerThread]:
    w = WorkerThread(settings, n)
    try:
        yield w
    finally:
        w.stop()


def remember_crash(memory_url: str, scene: Scene, action: str) -> None:
    """Store in the memory service that ``action`` in ``scene`` was followed by a crash."""
    from telldrive.driving.scene import scene_features

    record = {
        "scenario": scene.scenario,
        "z": scene_features(scene).tolist(),
        "scene_text": "the same scene",
        "action": action,
        "reasoning": f"{action} was followed by a crash",
        "reward": 0.0,
        "crashed": True,
        "omega": 10.0,
        "source": "episode",
        "episode": 4,
    }
    r = httpx.post(f"{memory_url}/memories", json=record)
    assert r.status_code in (200, 201), r.text
