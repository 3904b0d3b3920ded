"""The student service as a real process: uvicorn on a free port, a real redis-server.

- a client sending /decide continuously while new versions are published sees no error and
  sees the version change (hot reload over Redis pub/sub, in-flight requests unharmed);
- a mismatched checkpoint announced the same way is refused and the old model keeps serving;
- ``telldrive publish`` and ``POST /models/rollback`` work against the running server.
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from telldrive import registry
from tests.services.student.helpers import (
    example_observation,
    free_port,
    make_checkpoint,
    start_redis,
)

ROOT = Path(__file__).resolve().parents[2]
TOKEN = "system-token"
OBS = example_observation()


@pytest.fixture
def stack(tmp_path: Path) -> Iterator[dict[str, Any]]:
    redis_proc, redis_url = start_redis(tmp_path)
    port = free_port()
    reg = tmp_path / "registry"
    env = {
        **os.environ,
        "TELLDRIVE_STUDENT_REGISTRY": str(reg),
        "TELLDRIVE_STUDENT_REDIS_URL": redis_url,
        "TELLDRIVE_API_TOKEN": TOKEN,
        "PYTHONPATH": str(ROOT),
    }
    try:
        with open(tmp_path / "server.log", "wb") as log:
            server = subprocess.Popen(
                [sys.executable, "-m", "telldrive.cli", "serve", "student", "--port", str(port)],
                cwd=ROOT,
                env=env,
                stdout=log,
                stderr=subprocess.STDOUT,
            )
            url = f"http://127.0.0.1:{port}"
            deadline = time.monotonic() + 30
            while True:
                try:
                    httpx.get(url + "/healthz", timeout=1)
                    break
                except httpx.HTTPError:
                    if time.monotonic() > deadline or server.poll() is not None:
                        server.kill()
                        raise RuntimeError((tmp_path / "server.log").read_text()) from None
                    time.sleep(0.05)
            try:
                yield {
                    "url": url,
                    "redis_url": redis_url,
                    "registry": reg,
                    "env": env,
                    "tmp": tmp_path,
                }
            finally:
                server.terminate()
                server.wait(10)
    finally:
        redis_proc.terminate()
        redis_proc.wait(10)


def _wait_for(check: Any, timeout: float = 15.0) -> None:
    deadline = time.monotonic() + timeout
    while not check():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.02)


def test_continuous_decisions_see_no_error_across_hot_reloads(stack: dict[str, Any]) -> None:
    url, reg, tmp = stack["url"], stack["registry"], stack["tmp"]
    assert httpx.get(url + "/healthz").status_code == 200  # alive: it serves without a model
    assert httpx.get(url + "/readyz").status_code == 503  # not ready: nothing published yet
    first = make_checkpoint(tmp / "c1", "intersection", seed=1)
    cli = subprocess.run(
        [sys.executable, "-m", "telldrive.cli", "publish", str(first), "--scenario",
         "intersection"],
        env=stack["env"], cwd=ROOT, capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert cli.returncode == 0, cli.stderr
    assert "published intersection v1" in cli.stdout
    _wait_for(lambda: httpx.get(url + "/readyz").status_code == 200)

    seen: list[int] = []
    failures: list[str] = []
    stop = threading.Event()

    def client() -> None:
        with httpx.Client(base_url=url, timeout=10) as http:  # keep-alive
            while not stop.is_set():
                try:
                    r = http.post("/decide", json={"scenario": "intersection", "observation": OBS})
                except httpx.HTTPError as exc:
                    failures.append(repr(exc))
                    continue
                if r.status_code != 200:
                    failures.append(f"{r.status_code} {r.text}")
                else:
                    seen.append(r.json()["model_version"])

    threads = [threading.Thread(target=client) for _ in range(2)]
    for t in threads:
        t.start()
    try:
        _wait_for(lambda: len(seen) > 50)
        for seed in (2, 3):
            ckpt = make_checkpoint(tmp / f"c{seed}", "intersection", seed=seed)
            registry.publish(ckpt, reg, "intersection", redis_url=stack["redis_url"])
            _wait_for(lambda seed=seed: seen[-1] == seed)
        # a mismatched network (another observation shape) is refused; v3 keeps serving
        wrong = make_checkpoint(tmp / "wrong", "intersection", shape=(5, 7))
        registry.publish(wrong, reg, "intersection", redis_url=stack["redis_url"])
        _wait_for(lambda: httpx.get(url + "/models").json()["models"][0]["last_error"])
        n = len(seen)
        _wait_for(lambda: len(seen) > n + 50)
    finally:
        stop.set()
        for t in threads:
            t.join(10)
    assert failures == []
    assert set(seen) == {1, 2, 3} and seen[-1] == 3
    # each client's versions only go up (one list for both: check the switch points)
    assert seen.index(3) > seen.index(2) > seen.index(1)

    view = httpx.get(url + "/models").json()["models"][0]
    assert view["version"] == 3 and view["registry_current"] == 4
    assert "expects observations of shape" in view["last_error"]
    # rollback: the registry moves back to v3 (the version before the refused v4)
    auth = {"Authorization": f"Bearer {TOKEN}"}
    assert (
        httpx.post(url + "/models/rollback", json={"scenario": "intersection"}).status_code == 401
    )
    r = httpx.post(url + "/models/rollback", json={"scenario": "intersection"}, headers=auth)
    assert r.status_code == 200 and r.json()["version"] == 3, r.text
    r = httpx.post(url + "/models/rollback", json={"scenario": "intersection"}, headers=auth)
    assert r.status_code == 200 and r.json()["version"] == 2, r.text
    body = {"scenario": "intersection", "observation": OBS}
    assert httpx.post(url + "/decide", json=body).json()["model_version"] == 2
    metrics = httpx.get(url + "/metrics").text
    assert 'telldrive_student_reloads_total{scenario="intersection",status="refused"}' in metrics
    assert 'telldrive_student_decide_seconds_bucket{le="0.001",scenario="intersection"' in metrics
