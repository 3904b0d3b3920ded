"""``telldrive up`` as a real process: redis-server, the services and two teacher queue workers
come up, a tiny training run goes through the trainer service, the student serves the checkpoint
it published, SIGTERM stops every child, and a second ``up`` finds the data the first one left.
A teacher worker killed with SIGKILL mid-run loses no advice request and answers none twice;
the run's flagged evaluation episodes become lessons in the memory service."""

from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from telldrive import queues, testing
from telldrive.cli.up import SERVICES, TEACHER_WORKERS, WORKER_MIN_UPTIME_S, free_port_block, ports
from telldrive.rl import load_checkpoint
from tests.services.student.helpers import example_observation

ROOT = Path(__file__).resolve().parents[2]
TOKEN = "up-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
OBS = example_observation()
TINY_RUN = {
    "scenario": "intersection",
    "algo": "la-ppo",
    "teacher": "remote",  # advice from the teacher service, over its Redis Streams queue
    "steps": 60,
    "rollout_steps": 30,
    "batch_size": 16,
    "epochs": 1,
    "eval_every": 30,
    "eval_episodes": 1,
    "num_envs": 1,
}

needs_redis = pytest.mark.skipif(
    shutil.which("redis-server") is None, reason="redis-server is not installed"
)


def children_of(pid: int) -> list[int]:
    out = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
            out.append(int(entry.name))
    return out


def wait_for(check: Callable[[], Any], timeout: float, what: str) -> Any:
    return testing.wait_for(check, timeout, what, every=0.2)


class Up:
    def __init__(self, data: Path, log: Path, students: bool = False, **extra_env: str) -> None:
        self.base, self.redis_port = free_port_block()
        self.urls = {n: f"http://127.0.0.1:{p}" for n, p in ports(self.base).items()}
        self.log = log
        env = {**os.environ, "TELLDRIVE_API_TOKEN": TOKEN, "PYTHONPATH": str(ROOT), **extra_env}
        with log.open("wb") as f:
            self.proc = subprocess.Popen(
                [sys.executable, "-m", "telldrive.cli", "up", "--data-dir", str(data),
                 "--base-port", str(self.base), "--redis-port", str(self.redis_port),
                 "--students" if students else "--no-students"],
                cwd=ROOT, env=env, stdout=f, stderr=subprocess.STDOUT,
            )  # fmt: skip

    def ready(self) -> bool:
        if self.proc.poll() is not None:
            raise AssertionError(f"telldrive up exited:\n{self.log.read_text()}")
        # the line itself: "ready" alone is in "address already in use" too
        return "ready; Ctrl-C stops everything" in self.log.read_text()

    def close(self) -> None:
        """After a failure: SIGTERM (up stops its children), then SIGKILL for all that remain."""
        if self.proc.poll() is not None:
            return
        kids = children_of(self.proc.pid)
        self.proc.send_signal(signal.SIGTERM)
        try:
            self.proc.wait(60)
        except subprocess.TimeoutExpired:
            for pid in [self.proc.pid, *kids]:
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGKILL)
            self.proc.wait()

    def stop(self) -> list[int]:
        """SIGTERM; returns the children that were running."""
        kids = children_of(self.proc.pid)
        self.proc.send_signal(signal.SIGTERM)
        assert self.proc.wait(60) == 0, self.log.read_text()
        return kids


@contextlib.contextmanager
def running_up(
    data: Path, log: Path, what: str = "telldrive up to be ready", **kw: Any
) -> Iterator[Up]:
    """``Up(data, log, **kw)`` once ready (waiting for ``what``); closed however the block ends
    (``Up.close``: nothing left running after a failure)."""
    up = Up(data, log, **kw)
    try:
        wait_for(up.ready, 90, what)
        yield up
    finally:
        up.close()


@needs_redis
def test_up_trains_publishes_serves_and_stops(tmp_path: Path) -> None:
    data = tmp_path / "data"
    with running_up(data, tmp_path / "up1.log") as up:
        for name in SERVICES:
            assert up.urls[name] in up.log.read_text()
        trainer = up.urls["trainer"]
        assert httpx.post(f"{trainer}/runs", json=TINY_RUN).status_code == 401
        r = httpx.post(f"{trainer}/runs", json=TINY_RUN, headers=AUTH)
        assert r.status_code == 201, r.text
        run_id = r.json()["id"]

        def done() -> dict[str, Any] | None:
            body: dict[str, Any] = httpx.get(f"{trainer}/runs/{run_id}").json()
            return body if body["status"] not in ("queued", "running") else None

        run = wait_for(done, 120, "the training run")
        assert run["status"] == "finished", run
        assert run["progress"]["steps_done"] == 60 and run["progress"]["latest_eval"]
        # The teacher's queue workers answered the run's advice requests (the teacher service
        # shows the counts all its worker processes keep in Redis).
        metrics = httpx.get(f"{up.urls['teacher']}/metrics").text
        answered = [
            float(line.rsplit(" ", 1)[1])
            for line in metrics.splitlines()
            if line.startswith('telldrive_teacher_queue_group_entries{outcome="answered"}')
        ]
        assert answered and answered[0] > 0, metrics
        # ... and every process' advice is counted in one place, which the dashboard reads:
        # the queue workers gave it, not the service's own process.
        all_advice = sum(
            float(line.rsplit(" ", 1)[1])
            for line in metrics.splitlines()
            if line.startswith("telldrive_teacher_all_advice_total{")
        )
        assert all_advice >= answered[0], metrics
        assert "telldrive_teacher_all_advise_seconds_count" in metrics

        def dashboard_sees_it() -> dict[str, Any] | None:
            tea = httpx.get(f"{up.urls['dashboard']}/api/overview").json().get("teacher") or {}
            return tea if sum(tea.get("advice", {}).values()) >= answered[0] else None

        tea = wait_for(dashboard_sees_it, 30, "the dashboard to count the workers' advice")
        assert tea["scope"] == "all processes" and tea["latency"]["count"] >= answered[0]
        reflect = run["progress"]["reflect"]  # the run reflected on the teacher service
        assert reflect is not None and reflect["reflect_failed"] == 0, reflect
        version = run["progress"]["published_version"]
        assert version is not None
        # The service's runs record their new best checkpoints (TELLDRIVE_TRAINER_VIDEOS,
        # default 3) and serve the videos over HTTP: an MP4 a browser can play.
        videos = httpx.get(f"{trainer}/runs/{run_id}/videos").json()
        assert videos and videos[0]["media_type"] == "video/mp4", videos
        assert videos[0]["name"].startswith("best-step") and videos[0]["step"] is not None
        clip = httpx.get(f"{trainer}{videos[0]['url']}")
        assert clip.status_code == 200 and clip.headers["content-type"] == "video/mp4"
        assert clip.content[4:8] == b"ftyp" and len(clip.content) == videos[0]["size_bytes"]
        missing = httpx.get(f"{trainer}/runs/{run_id}/videos/run.json")
        assert missing.status_code == 404 and "no video" in missing.json()["message"]

        def served() -> dict[str, Any] | None:
            r = httpx.post(
                f"{up.urls['student']}/decide",
                json={"scenario": "intersection", "observation": OBS},
            )
            return r.json() if r.status_code == 200 else None

        decision = wait_for(served, 20, "the student to serve the published model")
        assert str(decision["model_version"]) == version
        assert "telldrive_trainer_train_steps" in httpx.get(f"{trainer}/metrics").text

        long_run = httpx.post(f"{trainer}/runs", json={**TINY_RUN, "steps": 10**5}, headers=AUTH)
        long_id = long_run.json()["id"]
        wait_for(
            lambda: httpx.get(f"{trainer}/runs/{long_id}").json()["progress"]["steps_done"] > 0,
            60,
            "the long run's first iteration",
        )
        assert httpx.post(f"{trainer}/runs/{long_id}/stop", headers=AUTH).status_code == 202

        def stopped_run() -> dict[str, Any] | None:
            body: dict[str, Any] = httpx.get(f"{trainer}/runs/{long_id}").json()
            return body if body["status"] == "stopped" else None

        stopped = wait_for(stopped_run, 60, "the stopped run")
        _policy, cfg, *_ = load_checkpoint(Path(stopped["out"]) / "checkpoints" / "last")
        assert cfg.scenario == "intersection" and cfg.steps == 10**5
        latest = stopped["progress"]["published_version"] or version  # each run publishes its best
        kids = up.stop()
        assert len(kids) == 1 + len(SERVICES) + TEACHER_WORKERS  # redis, services, workers
        for pid in kids:
            assert not Path(f"/proc/{pid}").exists(), f"child {pid} still there"
    assert (data / "memory.sqlite3").exists() and (data / "runs" / "runs.json").exists()

    # the second `up` finds what the first one left
    with running_up(data, tmp_path / "up2.log", "the second telldrive up") as again:
        runs = httpx.get(f"{again.urls['trainer']}/runs").json()
        assert [r["id"] for r in runs] == [run_id, long_id]
        assert [r["status"] for r in runs] == ["finished", "stopped"]
        ready = httpx.get(f"{again.urls['student']}/readyz")  # ready: the model loaded at start
        assert ready.status_code == 200 and ready.json()["models"]["intersection"] == int(latest)
        for pid in again.stop():
            assert not Path(f"/proc/{pid}").exists(), f"child {pid} still there"


def _probed(ready: bool) -> Any:
    """An app whose /healthz answers 200 and whose /readyz answers 200 when ``ready``."""
    from fastapi import FastAPI
    from fastapi.responses import JSONResponse

    app = FastAPI()

    @app.get("/healthz")
    def healthz() -> dict[str, str]:
        return {"state": "alive"}

    @app.get("/readyz")
    def readyz() -> JSONResponse:
        return JSONResponse(
            {"state": "ready" if ready else "index does not match"}, 200 if ready else 503
        )

    return app


def test_up_waits_on_each_services_probe(tmp_path: Path) -> None:
    """The student (liveness) passes without a model; memory waits for its /readyz."""
    from telldrive.cli.up import PROBES, _Child, _wait_healthy
    from tests.services.teacher.helpers import serve

    sleeper = subprocess.Popen(["sleep", "60"])
    try:
        with serve(_probed(False)) as not_ready:
            child = _Child("student", sleeper, tmp_path / "s.log", url=not_ready.url)
            _wait_healthy([child], time.monotonic() + 5)  # /healthz 200 is enough
            memory = _Child("memory", sleeper, tmp_path / "m.log", url=not_ready.url)
            why = re.escape("did not come up in time: memory (readiness 503: index does not match)")
            with pytest.raises(RuntimeError, match=why):
                _wait_healthy([memory], time.monotonic() + 0.5)
        with serve(_probed(True)) as ready:
            for name in PROBES:
                child = _Child(name, sleeper, tmp_path / "x.log", url=ready.url)
                _wait_healthy([child], time.monotonic() + 5)
    finally:
        sleeper.kill()
        sleeper.wait()


def test_up_without_redis_says_how_to_install_it(tmp_path: Path) -> None:
    bindir = tmp_path / "bin"
    bindir.mkdir()
    env = {**os.environ, "PATH": str(bindir)}
    r = subprocess.run(
        [sys.executable, "-m", "telldrive.cli", "up", "--data-dir", str(tmp_path / "d")],
        cwd=ROOT, env=env, capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert r.returncode == 2
    assert "apt-get install redis-server" in r.stderr and "Traceback" not in r.stderr


def test_up_refuses_a_port_in_use(tmp_path: Path) -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        busy = int(s.getsockname()[1])
        r = subprocess.run(
            [sys.executable, "-m", "telldrive.cli", "up", "--data-dir", str(tmp_path / "d"),
             "--base-port", str(busy)],
            cwd=ROOT, capture_output=True, text=True, timeout=60,
        )  # fmt: skip
    assert r.returncode == 2 and f"port {busy} (memory) is in use" in r.stderr


@needs_redis
def test_a_dying_service_stops_everything(tmp_path: Path) -> None:
    with running_up(tmp_path / "data", tmp_path / "up.log") as up:
        kids = children_of(up.proc.pid)
        memory_port = ports(up.base)["memory"]
        (victim,) = [
            pid
            for pid in kids
            if f"--port\0{memory_port}\0" in Path(f"/proc/{pid}/cmdline").read_text()
        ]
        os.kill(victim, signal.SIGKILL)
        assert up.proc.wait(60) == 1
        assert "memory exited with -9" in up.log.read_text()
        for pid in kids:
            assert not Path(f"/proc/{pid}").exists(), f"child {pid} still there"


def _gone(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return True
    return stat.rsplit(")", 1)[1].split()[0] == "Z"  # a zombie of an init that does not reap


@needs_redis
def test_children_die_with_a_killed_up(tmp_path: Path) -> None:
    with running_up(tmp_path / "data", tmp_path / "up.log") as up:
        kids = children_of(up.proc.pid)
        up.proc.kill()
        up.proc.wait()
        wait_for(lambda: all(_gone(pid) for pid in kids), 30, "the orphans to exit")


def worker_pids(up: Up) -> list[int]:
    return [
        pid
        for pid in children_of(up.proc.pid)
        if "\0teacher\0worker\0" in Path(f"/proc/{pid}/cmdline").read_text()
    ]


@needs_redis
def test_a_killed_teacher_worker_loses_no_advice_and_flagged_episodes_become_lessons(
    tmp_path: Path,
) -> None:
    import redis

    # An LLM endpoint that accepts connections and never answers: every advice waits for the
    # timeout, then falls back to the rule teacher, so each worker holds its entries a while.
    llm = socket.socket()
    llm.bind(("127.0.0.1", 0))
    llm.listen(1024)
    with (
        contextlib.closing(llm),
        running_up(
            tmp_path / "data",
            tmp_path / "up.log",
            TELLDRIVE_TEACHER_BACKEND="openai",
            TELLDRIVE_TEACHER_OPENAI_BASE_URL=f"http://127.0.0.1:{llm.getsockname()[1]}/v1",
            TELLDRIVE_TEACHER_OPENAI_API_KEY="unused",
            TELLDRIVE_TEACHER_MAX_RETRIES="0",
            TELLDRIVE_TEACHER_TIMEOUT_S="0.4",
            TELLDRIVE_TEACHER_CLAIM_IDLE_MS="1500",
        ) as up,
        contextlib.closing(redis.Redis(port=up.redis_port)) as r,
    ):
        ready_at = time.monotonic()
        workers = worker_pids(up)
        assert len(workers) == TEACHER_WORKERS
        time.sleep(max(0.0, WORKER_MIN_UPTIME_S - (time.monotonic() - ready_at)))
        trainer = up.urls["trainer"]
        body = {**TINY_RUN, "eval_episodes": 3}
        run_id = httpx.post(f"{trainer}/runs", json=body, headers=AUTH).json()["id"]

        def holding(pid: int) -> int:
            """How many entries worker ``pid`` has read and not acknowledged."""
            try:
                consumers = r.xinfo_consumers(queues.REQUESTS, queues.GROUP)
            except redis.ResponseError:  # no group before the first request
                return 0
            return sum(
                int(c["pending"])
                for c in consumers
                if int(c["name"].decode().rsplit("-", 2)[1]) == pid
            )

        def kill_a_busy_worker() -> tuple[int, int] | None:
            """SIGKILL a worker in the middle of a batch: (its pid, the entries it held)."""
            for pid in workers:
                if holding(pid) == 0:
                    continue
                os.kill(pid, signal.SIGSTOP)  # it cannot ack now: what it holds is final
                held = holding(pid)
                if held:
                    os.kill(pid, signal.SIGKILL)
                    return pid, held
                os.kill(pid, signal.SIGCONT)  # it had just acked; try again
            return None

        victim, lost = wait_for(kill_a_busy_worker, 90, "a worker holding advice requests")

        def done() -> dict[str, Any] | None:
            body: dict[str, Any] = httpx.get(f"{trainer}/runs/{run_id}").json()
            return body if body["status"] not in ("queued", "running") else None

        run = wait_for(done, 180, "the training run")
        assert run["status"] == "finished", run
        assert run["progress"]["steps_done"] == TINY_RUN["steps"]

        # Every advice request was answered, once: one stored result per request, none lost.
        log = [json.loads(x) for x in (Path(run["out"]) / "log.jsonl").read_text().splitlines()]
        train = [x for x in log if x["type"] == "train"]
        assert train[0]["teacher_coverage"] == 1.0 and train[-1]["teacher_misses"] == 0
        entries = r.xrange(queues.REQUESTS)
        ids = [queues.decode_request(fields[b"body"]).request_id for _, fields in entries]
        assert len(ids) == len(set(ids)) > 0
        results = queues.fetch_results(r, ids)
        assert all(x is not None and x.advice is not None for x in results)
        stats = queues.stats(r)
        assert stats["answered"] == len(ids), stats  # a result is stored once per request
        assert stats["reclaimed"] >= lost, stats  # the survivor took over the dead one's entries
        assert r.xpending(queues.REQUESTS, queues.GROUP)["pending"] == 0
        assert r.xlen(queues.DEAD_LETTER) == 0
        metrics = httpx.get(f"{up.urls['teacher']}/metrics").text
        assert (
            f'telldrive_teacher_queue_group_entries{{outcome="answered"}} {len(ids)}.0' in metrics
        )

        # up restarted the killed worker and kept everything else running.
        assert up.proc.poll() is None
        assert "teacher-worker-" in up.log.read_text() and "restarted" in up.log.read_text()
        again = worker_pids(up)
        assert len(again) == TEACHER_WORKERS and victim not in again

        # The run's flagged evaluation episodes went to the teacher's /reflect: lessons in memory.
        reflect = run["progress"]["reflect"]
        assert reflect["reflect_failed"] == 0 and reflect["reflect_sent"] >= 1, reflect
        lessons = httpx.get(f"{up.urls['memory']}/lessons", params={"scenario": "intersection"})
        assert len(lessons.json()) == reflect["reflect_lessons"] > 0
        for pid in up.stop():
            assert not Path(f"/proc/{pid}").exists(), f"child {pid} still there"
