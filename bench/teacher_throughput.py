"""Teacher throughput: advices per second with the rule backend over REST and over the queue,
and the latency that prompt building and retrieval add per scene.

Starts its own redis-server, teacher service and queue workers (and a memory service for the
retrieval numbers) on free ports; the peer in the same run is the rule teacher called in-process.

    .venv/bin/python bench/teacher_throughput.py --seconds 5 --workers 2
"""

from __future__ import annotations

import argparse
import asyncio
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from _report import header  # bench/ (the script's own folder)  # noqa: E402

from telldrive.schemas import SCENARIOS, Scene  # noqa: E402
from telldrive.teachers import RuleTeacher  # noqa: E402
from telldrive.teachers.remote import RemoteTeacher  # noqa: E402
from telldrive.testing import RedisServer, free_port  # noqa: E402

FIXTURES = ROOT / "tests" / "teachers" / "fixtures"


def scenes() -> list[Scene]:
    return [
        Scene.model_validate_json((FIXTURES / f"scene_{s}.json").read_text()) for s in SCENARIOS
    ]


def spawn(args: list[str], log: Path, **env: str) -> subprocess.Popen[bytes]:
    return subprocess.Popen(
        [sys.executable, "-m", "telldrive.cli", *args],
        cwd=ROOT,
        env={**os.environ, **env},
        stdout=log.open("w"),
        stderr=subprocess.STDOUT,
    )


def wait_http(url: str, proc: subprocess.Popen[bytes], timeout: float = 60) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"{url}: the server exited")
        try:
            if httpx.get(f"{url}/healthz", timeout=1).status_code == 200:
                return
        except httpx.HTTPError:
            time.sleep(0.1)
    raise TimeoutError(url)


def rate(fn: Any, per_call: int, seconds: float) -> float:
    fn()  # warm up
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        fn()
        n += per_call
    return n / (time.perf_counter() - t0)


def bench_rest(url: str, batch: list[Scene], seconds: float) -> tuple[float, float]:
    one = {"scene": batch[0].model_dump(mode="json")}
    many = {"scenes": [s.model_dump(mode="json") for s in batch]}
    with httpx.Client(base_url=url, timeout=30) as http:
        single = rate(lambda: http.post("/advise", json=one).raise_for_status(), 1, seconds)
        batched = rate(
            lambda: http.post("/advise", json=many).raise_for_status(), len(batch), seconds
        )
    return single, batched


def bench_queue(redis_url: str, batch: list[Scene], seconds: float) -> tuple[float, int]:
    teacher = RemoteTeacher(redis_url, deadline_s=30)
    missed = 0

    def once() -> None:
        nonlocal missed
        missed += sum(a is None for a in teacher.advise(batch))

    r = rate(once, len(batch), seconds)
    teacher.close()
    return r, missed


def bench_prompt(memory_url: str, scene_list: list[Scene], rounds: int) -> dict[str, float]:
    """Per-scene latency [ms]: rule advice alone, and prompt building with and without retrieval."""
    from services.teacher.metrics import TeacherMetrics  # as in the service: Prometheus counts
    from telldrive.teachers.config import EngineConfig
    from telldrive.teachers.engine import open_engine

    async def run() -> dict[str, float]:
        out: dict[str, list[float]] = {"rule": [], "prompt": [], "prompt+retrieval": []}
        local = EngineConfig.from_env(memory_url=None)
        remote = EngineConfig.from_env(memory_url=memory_url, lessons_ttl_s=0.0)
        async with (
            open_engine(local, TeacherMetrics()) as bare,
            open_engine(remote, TeacherMetrics()) as full,
        ):
            for _ in range(rounds):
                for s in scene_list:
                    t0 = time.perf_counter()
                    bare.rule.advise_one(s)
                    t1 = time.perf_counter()
                    await bare.messages(s)
                    t2 = time.perf_counter()
                    await full.messages(s)
                    t3 = time.perf_counter()
                    out["rule"].append(t1 - t0)
                    out["prompt"].append(t2 - t1)
                    out["prompt+retrieval"].append(t3 - t2)
        return {k: statistics.median(v) * 1000 for k, v in out.items()}

    return asyncio.run(run())


def seed_memory(url: str, scene_list: list[Scene], n: int) -> None:
    from telldrive.driving.scene import scene_features
    from telldrive.driving.text import describe_scene
    from telldrive.memory_client import MemoryClient
    from telldrive.schemas import MemoryCreate

    rng = np.random.default_rng(0)
    records = []
    for s in scene_list:
        z = scene_features(s)
        for _ in range(n):
            records.append(
                MemoryCreate(
                    scenario=s.scenario,
                    z=(z + rng.normal(scale=0.05, size=z.shape)).tolist(),
                    scene_text=describe_scene(s),
                    action=s.available_actions[0],
                    reasoning="seeded for the benchmark",
                    source="seed",
                )
            )
    with MemoryClient(url) as memory:
        memory.add(records)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=5.0, help="per measurement")
    ap.add_argument("--batch", type=int, default=256, help="scenes per REST batch / queue call")
    ap.add_argument("--workers", type=int, default=2, help="worker processes (1 consumer each)")
    ap.add_argument("--out", default=str(ROOT / "bench" / "results" / "teacher-throughput.md"))
    args = ap.parse_args()

    load = os.getloadavg()[0]
    base = scenes()
    batch = (base * (args.batch // len(base) + 1))[: args.batch]
    tmp = Path(tempfile.mkdtemp(prefix="teacher-bench-"))
    procs: list[subprocess.Popen[bytes]] = []
    redis_server: RedisServer | None = None
    try:
        redis_server = RedisServer(tmp)
        redis_url = redis_server.url
        t_port, m_port = free_port(), free_port()
        t_url, m_url = f"http://127.0.0.1:{t_port}", f"http://127.0.0.1:{m_port}"
        teacher = spawn(["serve", "teacher", "--port", str(t_port)], tmp / "teacher.log")
        memory = spawn(
            ["serve", "memory", "--port", str(m_port)],
            tmp / "memory.log",
            TELLDRIVE_MEMORY_DB_PATH=str(tmp / "memory.sqlite3"),
        )
        procs += [teacher, memory]
        wait_http(t_url, teacher)
        wait_http(m_url, memory)

        peer = rate(lambda: RuleTeacher().advise(batch), len(batch), args.seconds)
        single, batched = bench_rest(t_url, batch, args.seconds)

        for i in range(args.workers):
            procs.append(
                spawn(
                    ["teacher", "worker", "--redis-url", redis_url, "--workers", "1"],
                    tmp / f"worker{i}.log",
                    TELLDRIVE_TEACHER_CONSUMER_PREFIX=f"bench{i}",
                    TELLDRIVE_TEACHER_BATCH_SIZE="64",
                )
            )
        time.sleep(3.0)  # the workers import and join the group
        queued, missed = bench_queue(redis_url, batch, args.seconds)

        seed_memory(m_url, base, 20)
        lat = bench_prompt(m_url, base, rounds=30)
    finally:
        for p in procs:
            p.terminate()
        for p in procs:
            p.wait(timeout=30)
        if redis_server is not None:
            redis_server.stop()
        shutil.rmtree(tmp, ignore_errors=True)

    rows = [
        ("rule teacher in-process (peer)", f"{peer:,.0f}", "1.00"),
        ("REST, one scene per request", f"{single:,.0f}", f"{single / peer:.2f}"),
        (f"REST, {args.batch} scenes per request", f"{batched:,.0f}", f"{batched / peer:.2f}"),
        (
            f"queue, {args.workers} worker processes, {args.batch} per call",
            f"{queued:,.0f}",
            f"{queued / peer:.2f}",
        ),
    ]
    lat_rows = [
        ("rule advice (in-process)", f"{lat['rule']:.3f}"),
        ("prompt building (no memory service)", f"{lat['prompt']:.3f}"),
        ("prompt building + retrieval (3 memories, lessons)", f"{lat['prompt+retrieval']:.3f}"),
    ]
    lines = [
        "# Teacher throughput (rule backend)",
        "",
        *(f"- {line}" for line in header()),
        f"- shared with other jobs (compare ratios); load average at start {load:.2f}",
        f"- queue: {missed} of the requests missed the 30 s deadline",
        "",
        "| path | advices/s | ratio to peer |",
        "|---|---:|---:|",
        *[f"| {a} | {b} | {c} |" for a, b, c in rows],
        "",
        "| added latency per scene | median ms |",
        "|---|---:|",
        *[f"| {a} | {b} |" for a, b in lat_rows],
        "",
        "Target: at least 500 advices/s over the queue.",
        "",
    ]
    text = "\n".join(lines)
    print(text)
    Path(args.out).write_text(text)


if __name__ == "__main__":
    main()
