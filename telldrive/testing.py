"""Real processes for the tests and the benchmarks: a free port, a throwaway redis-server, a
``telldrive serve`` process, waiting for a condition, and FastAPI test clients.

One copy, shared by ``tests/`` and ``bench/``; nothing in the library's own code paths uses it.
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

HOST = "127.0.0.1"
ROOT = Path(__file__).resolve().parents[1]
T = TypeVar("T")


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on now (and that nothing will answer on,
    as long as nobody takes it)."""
    with socket.socket() as s:
        s.bind((HOST, 0))
        return int(s.getsockname()[1])


def wait_for(
    check: Callable[[], T], timeout: float = 10.0, what: str = "the condition", every: float = 0.02
) -> T:
    """Call ``check`` until it returns something truthy, and return that; ``TimeoutError``
    naming ``what`` after ``timeout`` seconds."""
    deadline = time.monotonic() + timeout
    while True:
        value = check()
        if value:
            return value
        if time.monotonic() > deadline:
            raise TimeoutError(f"{what} not met within {timeout:g} s")
        time.sleep(every)


class RedisServer:
    """Debian's redis-server on a free port, its files in ``directory``, no persistence;
    ``stop()`` (or the ``with`` block's end) terminates it."""

    def __init__(self, directory: Path, timeout: float = 10.0) -> None:
        import redis

        exe = shutil.which("redis-server") or "/usr/bin/redis-server"
        self.port = free_port()
        self.url = f"redis://{HOST}:{self.port}/0"
        self.proc = subprocess.Popen(
            [exe, "--port", str(self.port), "--bind", HOST, "--dir", str(directory),
             "--save", "", "--appendonly", "no"],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )  # fmt: skip
        self.client = redis.Redis.from_url(self.url)
        deadline = time.monotonic() + timeout
        while True:
            try:
                self.client.ping()
                # ours, not another server that holds the port (then ours has exited)
                if self.proc.poll() is not None:
                    raise RuntimeError(f"redis-server exited (port {self.port} taken?)")
                if self.client.config_get("dir")["dir"] != str(Path(directory).resolve()):
                    raise RuntimeError(f"port {self.port} answers for another redis-server")
                return
            except redis.ConnectionError:
                if time.monotonic() > deadline or self.proc.poll() is not None:
                    self.proc.kill()
                    raise
                time.sleep(0.02)

    def stop(self) -> None:
        self.client.close()
        if self.proc.poll() is None:
            self.proc.terminate()
            self.proc.wait(timeout=10)

    def __enter__(self) -> RedisServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


@dataclass
class Service:
    """A ``telldrive serve NAME`` process on 127.0.0.1; its output goes to ``log``."""

    name: str
    url: str
    proc: subprocess.Popen[bytes]
    log: Path

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


def spawn_service(
    name: str,
    env: dict[str, str],
    log: Path,
    *,
    ready_path: str = "/healthz",
    timeout: float = 60.0,
    port: int | None = None,
) -> Service:
    """Start ``telldrive serve NAME`` with ``env`` over the caller's environment and return once
    ``ready_path`` answers over HTTP (any status: alive, ready or not). ``RuntimeError`` with
    the process's log if it exits or does not answer within ``timeout`` seconds."""
    import httpx

    port = port or free_port()
    with log.open("wb") as out:
        proc = subprocess.Popen(
            [sys.executable, "-m", "telldrive.cli", "serve", name, "--port", str(port)],
            cwd=ROOT,
            env={**os.environ, "PYTHONPATH": str(ROOT), **env},
            stdout=out,
            stderr=subprocess.STDOUT,
        )
    service = Service(name, f"http://{HOST}:{port}", proc, log)
    deadline = time.monotonic() + timeout
    while True:
        try:
            httpx.get(service.url + ready_path, timeout=1)
            return service
        except httpx.HTTPError:
            if proc.poll() is not None or time.monotonic() > deadline:
                service.stop()
                raise RuntimeError(f"{name} did not start:\n{log.read_text()}") from None
            time.sleep(0.05)


@contextmanager
def client_factory(build: Callable[..., Any], **client_kw: Any) -> Iterator[Callable[..., Any]]:
    """``make(**settings)`` -> a started ``fastapi.testclient.TestClient`` of ``build(...)``'s
    app (its lifespan run); every client made is closed at the end."""
    from fastapi.testclient import TestClient

    clients: list[TestClient] = []

    def make(*args: Any, **kw: Any) -> TestClient:
        client = TestClient(build(*args, **kw), **client_kw)
        client.__enter__()
        clients.append(client)
        return client

    try:
        yield make
    finally:
        for c in clients:
            c.__exit__(None, None, None)
