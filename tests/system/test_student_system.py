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
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from telldrive import registry
from telldrive.testing import RedisServer, spawn_service, wait_for
from tests.services.student.helpers import example_observation, make_checkpoint

ROOT = Path(__file__).resolve().parents[2]
TOKEN = "system-token"
OBS = example_observation()


@pytest.fixture
def stack(tmp_path: Path) -> Iterator[dict[str, Any]]:
    reg = tmp_path / "registry"
    with RedisServer(tmp_path) as redis_server:
        service_env = {
            "TELLDRIVE_STUDENT_REGISTRY": str(reg),
            "TELLDRIVE_STUDENT_REDIS_URL": redis_server.url,
            "TELLDRIVE_API_TOKEN": TOKEN,
        }
        server = spawn_service("student", service_env, tmp_path / "server.log", timeout=30)
        try:
            yield {
                "url": server.url,
                "redis_url": redis_server.url,
                "registry": reg,
                "env": {**os.environ, "PYTHONPATH": str(ROOT), **service_env},
                "tmp": tmp_path,
            }
        finally:
            server.stop()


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
    wait_for(lambda: httpx.get(url + "/readyz").status_code == 200, 15)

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
        wait_for(lambda: len(seen) > 50, 15)
        for seed in (2, 3):
            ckpt = make_checkpoint(tmp / f"c{seed}", "intersection", seed=seed)
            registry.publish(ckpt, reg, "intersection", redis_url=stack["redis_url"])
            wait_for(lambda seed=seed: seen[-1] == seed, 15)
        # a mismatched network (another observation shape) is refused; v3 keeps serving
        wrong = make_checkpoint(tmp / "wrong", "intersection", shape=(5, 7))
        registry.publish(wrong, reg, "intersection", redis_url=stack["redis_url"])
        wait_for(lambda: httpx.get(url + "/models").json()["models"][0]["last_error"], 15)
        n = len(seen)
        wait_for(lambda: len(seen) > n + 50, 15)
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
