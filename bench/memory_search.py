"""Memory service benchmark: top-k search latency and insert throughput at growing store sizes.

For each size N (stored vectors, one scenario, capacity unlimited):
- insert throughput in-process: batches of 1000, and single-record transactions;
- search latency p50/p99 in-process (``MemoryStore.search``: generation check, index, row fetch)
  and for the index alone, against the peer that keeps no RAM index (read every vector from
  SQLite per query, then the same numpy cosine): the ratio is why the index lives in RAM;
- search latency p50/p99 and batch-insert throughput over HTTP, against a real uvicorn server.

    .venv/bin/python bench/memory_search.py --sizes 1000,10000,100000

Prints a table and writes bench/results/memory-search.md (command, date, machine, table).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from _report import header  # bench/ (the script's own folder)  # noqa: E402

from telldrive.memory import MemoryStore, StoreConfig  # noqa: E402
from telldrive.memory.index import normalize  # noqa: E402
from telldrive.schemas import MemoryCreate, ScenarioName, SearchRequest  # noqa: E402
from telldrive.testing import free_port  # noqa: E402

DIM = 29
SCENARIO: ScenarioName = "intersection"


def records(rng: np.random.Generator, n: int) -> list[MemoryCreate]:
    z = rng.normal(size=(n, DIM))
    return [
        MemoryCreate(scenario=SCENARIO, z=v.tolist(), scene_text="bench scene " * 20,
                     action="cruise", reasoning="bench reasoning " * 10)
        for v in z
    ]  # fmt: skip


def pct(samples: list[float]) -> tuple[float, float]:
    a = np.asarray(samples) * 1000.0
    return float(np.percentile(a, 50)), float(np.percentile(a, 99))


def timed(fn, queries: list[list[float]]) -> list[float]:  # type: ignore[no-untyped-def]
    out = []
    for q in queries:
        t = time.perf_counter()
        fn(q)
        out.append(time.perf_counter() - t)
    return out


def sqlite_scan_search(store: MemoryStore, q: list[float], k: int) -> list[int]:
    """The peer: no RAM index; every query reads all vectors of the scenario from SQLite."""
    raw = store.reader.raw_connection()
    try:
        rows = raw.execute("SELECT id, z FROM memories WHERE scenario = ?", (SCENARIO,)).fetchall()
    finally:
        raw.close()
    ids = np.fromiter((r[0] for r in rows), dtype=np.int64, count=len(rows))
    mat = np.frombuffer(b"".join(r[1] for r in rows), dtype=np.float32).reshape(len(rows), DIM)
    sims = mat @ normalize(np.asarray(q)) / np.linalg.norm(mat, axis=1)
    top = np.argpartition(-sims, k - 1)[:k]
    return ids[top[np.argsort(-sims[top])]].tolist()


def start_server(db: Path) -> tuple[subprocess.Popen[bytes], str]:
    port = free_port()
    env = {**os.environ, "TELLDRIVE_MEMORY_DB_PATH": str(db), "TELLDRIVE_MEMORY_CAPACITY": "0"}
    env.pop("TELLDRIVE_API_TOKEN", None)
    proc = subprocess.Popen(
        [sys.executable, "-m", "telldrive.cli", "serve", "memory", "--port", str(port)],
        cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    url = f"http://127.0.0.1:{port}"
    for _ in range(600):
        try:
            if httpx.get(f"{url}/healthz", timeout=1).status_code == 200:
                return proc, url
        except httpx.HTTPError:
            time.sleep(0.1)
    proc.kill()
    raise TimeoutError("server did not start")


def bench_size(n: int, queries: int, k: int, http: bool, rng: np.random.Generator) -> dict:
    row: dict[str, float] = {"n": n}
    with tempfile.TemporaryDirectory() as tmp:
        db = Path(tmp) / "bench.sqlite3"
        store = MemoryStore(StoreConfig(db_path=str(db), capacity=0)).open()
        t, done = time.perf_counter(), 0
        while done < n:
            batch = records(rng, min(1000, n - done))
            store.add(batch)
            done += len(batch)
        row["insert_batch_per_s"] = n / (time.perf_counter() - t)
        singles = records(rng, 100)
        t = time.perf_counter()
        for r in singles:
            store.add([r])
        row["insert_single_per_s"] = len(singles) / (time.perf_counter() - t)

        qs = rng.normal(size=(queries, DIM)).tolist()
        ix = store.index[SCENARIO]
        timed(lambda q: ix.search(normalize(np.asarray(q)), k), qs[:20])  # warm up
        row["index_p50"], row["index_p99"] = pct(
            timed(lambda q: ix.search(normalize(np.asarray(q)), k), qs)
        )
        row["inproc_p50"], row["inproc_p99"] = pct(
            timed(lambda q: store.search(SearchRequest(scenario=SCENARIO, z=q, k=k)), qs)
        )
        scan_qs = qs[: max(10, min(queries, 2_000_000 // n))]
        row["scan_p50"], row["scan_p99"] = pct(
            timed(lambda q: sqlite_scan_search(store, q, k), scan_qs)
        )
        store.close()
        t = time.perf_counter()
        reopened = MemoryStore(StoreConfig(db_path=str(db), capacity=0)).open()
        row["rebuild_ms"] = (time.perf_counter() - t) * 1000
        assert len(reopened.index[SCENARIO]) == n + len(singles)
        reopened.close()
        if http:
            proc, url = start_server(db)
            try:
                with httpx.Client(base_url=url, timeout=30) as client:
                    body = lambda q: {"scenario": SCENARIO, "z": q, "k": k}  # noqa: E731
                    timed(lambda q: client.post("/memories/search", json=body(q)), qs[:20])
                    row["http_p50"], row["http_p99"] = pct(
                        timed(lambda q: client.post("/memories/search", json=body(q)), qs)
                    )
                    batches = [
                        [r.model_dump(mode="json", exclude_none=True) for r in records(rng, 100)]
                        for _ in range(10)
                    ]
                    t = time.perf_counter()
                    for b in batches:
                        assert client.post("/memories", json=b).status_code == 201
                    row["http_insert_per_s"] = 1000 / (time.perf_counter() - t)
            finally:
                proc.terminate()
                proc.wait(timeout=30)
    return row


def table(rows: list[dict]) -> str:
    head = (
        "| N stored | search p50 / p99 in-process [ms] | index only [ms] "
        "| SQLite scan, no RAM index [ms] | scan / in-process (p50) "
        "| HTTP p50 / p99 [ms] | insert, batches of 1000 [rec/s] | insert, single [rec/s] "
        "| insert over HTTP, batches of 100 [rec/s] | open + index rebuild [ms] |"
    )
    lines = [head, "|" + "---|" * 10]
    for r in rows:
        http = f"{r['http_p50']:.2f} / {r['http_p99']:.2f}" if "http_p50" in r else "-"
        http_ins = f"{r['http_insert_per_s']:,.0f}" if "http_insert_per_s" in r else "-"
        lines.append(
            f"| {int(r['n']):,} | {r['inproc_p50']:.3f} / {r['inproc_p99']:.3f} "
            f"| {r['index_p50']:.3f} / {r['index_p99']:.3f} "
            f"| {r['scan_p50']:.2f} / {r['scan_p99']:.2f} | {r['scan_p50'] / r['inproc_p50']:.0f}x "
            f"| {http} | {r['insert_batch_per_s']:,.0f} | {r['insert_single_per_s']:,.0f} "
            f"| {http_ins} | {r['rebuild_ms']:.0f} |"
        )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--sizes", default="1000,10000,100000")
    parser.add_argument("--queries", type=int, default=500)
    parser.add_argument("--k", type=int, default=3)
    parser.add_argument("--no-http", action="store_true")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default=str(ROOT / "bench/results/memory-search.md"))
    args = parser.parse_args()
    rng = np.random.default_rng(args.seed)
    load = f"{os.getloadavg()[0]:.1f}"
    rows = []
    for n in (int(float(s)) for s in args.sizes.split(",")):
        rows.append(bench_size(n, args.queries, args.k, not args.no_http, rng))
        print(f"N={n:,} done", file=sys.stderr, flush=True)
    text = table(rows)
    print(text)
    report = (
        "# Memory service: search latency and insert throughput\n\n"
        + "\n".join(header("  "))
        + f"\nLoad average {load} at the start (shared, noisy: compare within a row)  \n"
        f"Vectors: {DIM} float32 (FEATURE_DIM), one scenario, top-{args.k}, "
        f"{args.queries} random queries per size; SQLite WAL, synchronous=FULL.\n\n"
        f"{text}\n"
    )
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(report)
    print(f"wrote {args.out}", file=sys.stderr)


if __name__ == "__main__":
    main()
