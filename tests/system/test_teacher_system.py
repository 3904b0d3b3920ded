"""The teacher as real processes: `telldrive serve teacher` and `telldrive teacher worker`
against a real redis-server; a worker killed with SIGKILL mid-stream loses no request."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from telldrive import queues
from telldrive.teachers.remote import RemoteTeacher
from tests.services.teacher.helpers import (
    RedisServer,
    all_scenes,
    free_port,
    load_scene,
    metric,
    wait_for,
)

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture
def redis_server(tmp_path: Path) -> Iterator[RedisServer]:
    server = RedisServer(tmp_path)
    yield server
    server.stop()


def start(tmp: Path, name: str, args: list[str], **env: str) -> subprocess.Popen[bytes]:
    log = open(tmp / f"{name}.log", "w")  # noqa: SIM115
    return subprocess.Popen(
        [sys.executable, "-m", "telldrive.cli", *args],
        cwd=ROOT,
        env={**os.environ, **env},
        stdout=log,
        stderr=subprocess.STDOUT,
    )


def stop(proc: subprocess.Popen[bytes], sig: int = signal.SIGTERM) -> None:
    if proc.poll() is None:
        proc.send_signal(sig)
        proc.wait(timeout=30)


def test_served_teacher_answers_rest_and_its_queue_workers(
    tmp_path: Path, redis_server: RedisServer
) -> None:
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    proc = start(
        tmp_path,
        "serve",
        ["serve", "teacher", "--host", "127.0.0.1", "--port", str(port)],
        TELLDRIVE_TEACHER_REDIS_URL=redis_server.url,
        TELLDRIVE_TEACHER_QUEUE_WORKERS="2",
        TELLDRIVE_TEACHER_BLOCK_MS="20",
    )
    try:

        def up() -> bool:
            assert proc.poll() is None, (tmp_path / "serve.log").read_text()
            try:
                return httpx.get(f"{url}/healthz", timeout=1).status_code == 200
            except httpx.HTTPError:
                return False

        wait_for(up, timeout=60, every=0.1)
        assert httpx.get(f"{url}/healthz").json()["queue_workers"] == 2
        scene = load_scene("intersection").model_dump(mode="json")
        r = httpx.post(f"{url}/advise", json={"scene": scene}, timeout=10)
        assert r.status_code == 200 and r.json()["advice"][0]["source"] == "rule"

        scenes = list(all_scenes().values()) * 10
        teacher = RemoteTeacher(redis_server.url, deadline_s=30)
        advice = teacher.advise(scenes)
        assert all(
            a is not None and a.action in s.available_actions
            for a, s in zip(advice, scenes, strict=True)
        )
        text = httpx.get(f"{url}/metrics").text
        assert metric(text, "telldrive_teacher_queue_entries_total", outcome="answered") == 30
    finally:
        stop(proc)


def test_worker_killed_mid_stream_loses_no_request_and_answers_each_once(
    tmp_path: Path, redis_server: RedisServer
) -> None:
    r = redis_server.client
    queues.ensure_group(r)
    n = 300
    ids = queues.publish(r, [load_scene("highway")] * n)
    env = {"TELLDRIVE_TEACHER_BATCH_SIZE": "4", "TELLDRIVE_TEACHER_CLAIM_IDLE_MS": "300"}
    args = ["teacher", "worker", "--redis-url", redis_server.url, "--workers", "1"]
    first = start(tmp_path, "w1", args, TELLDRIVE_TEACHER_CONSUMER_PREFIX="w1", **env)

    def answered() -> int:
        return sum(v is not None for v in r.mget([queues.result_key(i) for i in ids]))

    try:
        wait_for(lambda: answered() >= 20, timeout=60)
        stop(first, signal.SIGKILL)  # mid-stream: some entries read, not acked
        before = {
            i: v for i, v in zip(ids, r.mget([queues.result_key(i) for i in ids]), strict=True) if v
        }
        assert 20 <= len(before) < n
        second = start(tmp_path, "w2", args, TELLDRIVE_TEACHER_CONSUMER_PREFIX="w2", **env)
        try:
            wait_for(lambda: answered() == n, timeout=60)
            wait_for(lambda: r.xpending(queues.REQUESTS, queues.GROUP)["pending"] == 0, 30)
        finally:
            stop(second)
    finally:
        stop(first, signal.SIGKILL)
    after = dict(zip(ids, r.mget([queues.result_key(i) for i in ids]), strict=True))
    assert all(after[i] == v for i, v in before.items())  # never answered a second time
    results = queues.fetch_results(r, ids)
    assert all(x is not None and x.advice is not None for x in results)
    assert r.xlen(queues.DEAD_LETTER) == 0
