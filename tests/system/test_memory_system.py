"""The memory service as real processes: uvicorn servers on free ports, SQLite files in tmp dirs.

- several writer processes at once lose no record (over HTTP and straight into the file);
- kill -9 of the server mid-write loses no acknowledged record, and the index matches the table
  after the restart;
- the bearer token guards writes over real HTTP; `telldrive memory seed --url` fills a server.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest

from telldrive.memory_client import MemoryClient, MemoryServiceError
from telldrive.schemas import LessonCreate, LessonUpdate, MemoryCreate, SearchRequest
from telldrive.testing import free_port

ROOT = Path(__file__).resolve().parents[2]
DIM = 29

HTTP_WRITER = textwrap.dedent(
    """
    import json, sys, httpx, numpy as np
    url, ack = sys.argv[1], sys.argv[5]
    seed, batches, size = map(int, sys.argv[2:5])
    rng = np.random.default_rng(seed)
    with httpx.Client(base_url=url, timeout=30) as http, open(ack, "a") as out:
        for b in range(batches):
            z = rng.normal(size=(size, 29))
            body = [{"scenario": "intersection", "z": v.tolist(), "scene_text": f"w{seed}",
                     "action": "cruise", "episode": b} for v in z]
            try:
                r = http.post("/memories", json=body if size > 1 else body[0])
            except httpx.HTTPError:
                break  # the server is gone (the kill -9 test)
            if r.status_code != 201:
                sys.exit(f"unexpected {r.status_code}: {r.text}")
            for res, v in zip(r.json()["results"], z):
                assert res["status"] == "created", res
                out.write(json.dumps({"id": res["id"], "z": v.tolist()}) + "\\n")
            out.flush()
    """
)

DB_WRITER = textwrap.dedent(
    """
    import json, sys, numpy as np
    from telldrive.memory import MemoryStore, StoreConfig
    from telldrive.schemas import MemoryCreate
    db, seed, n, ack = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), sys.argv[4]
    rng = np.random.default_rng(seed)
    store = MemoryStore(StoreConfig(db_path=db, capacity=0)).open()
    with open(ack, "a") as out:
        for i in range(n):
            z = rng.normal(size=29)
            rec = MemoryCreate(scenario="intersection", z=z.tolist(), scene_text="db",
                               action="cruise", source="human")
            res = store.add([rec]).results[0]
            out.write(json.dumps({"id": res.id, "z": z.tolist()}) + "\\n")
            out.flush()
    store.close()
    """
)


class Server:
    def __init__(self, tmp: Path, db: Path, **env: str) -> None:
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.log = open(tmp / f"server-{self.port}.log", "w")  # noqa: SIM115
        environ = {**os.environ, "TELLDRIVE_MEMORY_DB_PATH": str(db), **env}
        environ.setdefault("TELLDRIVE_MEMORY_CAPACITY", "0")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "telldrive.cli", "serve", "memory", "--port", str(self.port)],
            cwd=ROOT,
            env=environ,
            stdout=self.log,
            stderr=subprocess.STDOUT,
        )
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            assert self.proc.poll() is None, (tmp / f"server-{self.port}.log").read_text()
            try:
                if httpx.get(f"{self.url}/healthz", timeout=1).status_code == 200:
                    return
            except httpx.HTTPError:
                time.sleep(0.1)
        raise TimeoutError("the memory server did not come up")

    def health(self) -> dict[str, Any]:
        body: dict[str, Any] = httpx.get(f"{self.url}/healthz", timeout=10).json()
        return body

    def all_ids(self) -> set[int]:
        ids: set[int] = set()
        offset = 0
        while True:
            page = httpx.get(
                f"{self.url}/memories", params={"limit": 1000, "offset": offset}, timeout=30
            ).json()
            ids |= {m["id"] for m in page["items"]}
            offset += 1000
            if offset >= page["total"]:
                return ids

    def stop(self, sig: int = signal.SIGTERM) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
            self.proc.wait(timeout=30)
        self.log.close()


@pytest.fixture
def servers(tmp_path: Path) -> Iterator[list[Server]]:
    started: list[Server] = []
    yield started
    for s in started:
        s.stop(signal.SIGKILL)


def acked(path: Path) -> list[dict[str, Any]]:
    return [json.loads(line) for line in path.read_text().splitlines()] if path.exists() else []


def python(code: str, *args: Any) -> subprocess.Popen[bytes]:
    return subprocess.Popen([sys.executable, "-c", code, *map(str, args)], cwd=ROOT)


def test_concurrent_writer_processes_lose_no_record(tmp_path: Path, servers: list[Server]) -> None:
    db = tmp_path / "memory.sqlite3"
    server = Server(tmp_path, db)
    servers.append(server)
    ack = tmp_path / "acked.jsonl"
    writers = [python(HTTP_WRITER, server.url, seed, 15, 4, ack) for seed in range(3)]
    writers.append(python(HTTP_WRITER, server.url, 3, 20, 1, ack))  # single records
    writers += [python(DB_WRITER, db, 10 + seed, 25, ack) for seed in range(2)]
    for w in writers:
        assert w.wait(timeout=120) == 0
    records = acked(ack)
    assert len(records) == 3 * 15 * 4 + 20 + 2 * 25
    assert server.all_ids() == {r["id"] for r in records}
    health = server.health()
    assert health["consistent"] and health["indexed"]["intersection"] == len(records)
    with MemoryClient(server.url) as memory:
        for r in records[:: len(records) // 10]:  # the server sees the direct writes too
            hit = memory.search(SearchRequest(scenario="intersection", z=r["z"], k=1)).hits[0]
            assert hit.memory.id == r["id"]


def test_kill_9_mid_write_loses_no_acknowledged_record(
    tmp_path: Path, servers: list[Server]
) -> None:
    db = tmp_path / "memory.sqlite3"
    server = Server(tmp_path, db)  # synchronous=FULL, the default
    servers.append(server)
    ack = tmp_path / "acked.jsonl"
    writers = [python(HTTP_WRITER, server.url, seed, 10_000, 5, ack) for seed in range(2)]
    deadline = time.monotonic() + 60
    while len(acked(ack)) < 100 and time.monotonic() < deadline:
        time.sleep(0.05)
    server.stop(signal.SIGKILL)  # mid-write: the writers are still posting
    for w in writers:
        assert w.wait(timeout=60) == 0
    records = acked(ack)
    assert len(records) >= 100

    restarted = Server(tmp_path, db)
    servers.append(restarted)
    stored = restarted.all_ids()
    assert {r["id"] for r in records} <= stored  # every acknowledged record is there
    health = restarted.health()
    assert health["consistent"], health
    assert health["indexed"]["intersection"] == len(stored)
    with MemoryClient(restarted.url) as memory:
        for r in records[:: max(1, len(records) // 20)]:
            hit = memory.search(SearchRequest(scenario="intersection", z=r["z"], k=1)).hits[0]
            assert hit.memory.id == r["id"] and hit.similarity > 0.999


def test_token_guards_writes_and_seed_fills_a_server(tmp_path: Path, servers: list[Server]) -> None:
    server = Server(tmp_path, tmp_path / "memory.sqlite3", TELLDRIVE_API_TOKEN="t0ken")
    servers.append(server)
    record = MemoryCreate(scenario="merge", z=[1.0] * DIM, scene_text="t", action="cruise")
    with MemoryClient(server.url) as anonymous, pytest.raises(MemoryServiceError) as err:
        anonymous.add(record)
    assert err.value.status_code == 401
    with MemoryClient(server.url, token="t0ken") as memory:
        assert memory.add(record).results[0].status == "created"
        lesson = memory.add_lesson(LessonCreate(scenario="merge", kind="prompt", text="yield"))
        off = memory.update_lesson(lesson.id, LessonUpdate(active=False))
        assert (off.id, off.active, off.text) == (lesson.id, False, "yield")
        assert memory.lessons("merge", active=True) == []
    with MemoryClient(server.url) as anonymous:  # reads need no token
        assert anonymous.search(SearchRequest(scenario="merge", z=np.ones(DIM).tolist())).hits
        assert [x.id for x in anonymous.lessons("merge")] == [lesson.id]
        with pytest.raises(MemoryServiceError) as err:
            anonymous.update_lesson(lesson.id, LessonUpdate(active=True))
        assert err.value.status_code == 401
    seed = subprocess.run(
        [sys.executable, "-m", "telldrive.cli", "memory", "seed", "--scenario", "highway",
         "--episodes", "1", "--max-steps", "2", "--stride", "1", "--url", server.url],
        cwd=ROOT, env={**os.environ, "TELLDRIVE_API_TOKEN": "t0ken"}, capture_output=True,
        text=True, timeout=120,
    )  # fmt: skip
    assert seed.returncode == 0, seed.stderr
    assert server.health()["records"]["highway"] >= 1
    server.stop()  # SIGTERM: a clean shutdown (uvicorn then re-raises the signal)
    assert server.proc.returncode in (0, -signal.SIGTERM)
    assert "Application shutdown complete" in Path(server.log.name).read_text()
