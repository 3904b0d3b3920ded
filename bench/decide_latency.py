"""Student service benchmark: forward pass, server time, loopback HTTP against the framework floor.

- in-process forward p50/p99 of one observation, per engine (numpy: the service default, torch
  eager under inference_mode with one thread), for v-ppo and la-ppo networks (random weights cost
  the same as trained ones);
- server time (the handler's own ``server_time_ms``: parse, model, reply) p50/p99;
- loopback HTTP p50/p99 and requests/s at 1 and 16 keep-alive connections, against a real
  uvicorn process (one worker, uvloop + httptools, access log off), and in the same run the
  same measurement against a trivial FastAPI endpoint that returns a constant (the framework
  floor), rounds alternating between the two; the best round of each is reported.

The load generator is a minimal asyncio HTTP/1.1 client (pre-built request bytes, one
connection per task) so that the client, which shares the machine, costs as little as possible.

    .venv/bin/python bench/decide_latency.py --seconds 3 --rounds 2

Prints a table and writes bench/results/decide-latency.md (command, date, machine, table).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import platform
import shutil
import socket
import subprocess
import sys
import tempfile
import textwrap
import time
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from services.student.engine import NumpyEngine, TorchEngine  # noqa: E402
from telldrive import registry  # noqa: E402
from tests.services.student.helpers import make_checkpoint  # noqa: E402

SERVER = textwrap.dedent(
    """
    import sys, uvicorn
    from fastapi import FastAPI, Response
    kind, port = sys.argv[1], int(sys.argv[2])
    if kind == "floor":
        app = FastAPI()

        @app.post("/decide")
        async def floor() -> Response:
            return Response(b'{"action": 1}', media_type="application/json")
    else:
        from services.student.app import create_app
        from services.student.settings import Settings
        app = create_app(Settings(registry=sys.argv[3], scenarios=["intersection"]))
    uvicorn.run(app, host="127.0.0.1", port=port, loop="uvloop", http="httptools",
                access_log=False, log_level="warning")
    """
)


def pct(ns: list[int] | np.ndarray) -> tuple[float, float]:
    a = np.asarray(ns, dtype=np.float64) / 1000.0
    return float(np.percentile(a, 50)), float(np.percentile(a, 99))


def forward_bench(policy_dir: Path, n: int) -> dict[str, tuple[float, float]]:
    import torch

    from telldrive.rl import load_checkpoint

    torch.set_num_threads(1)
    policy = load_checkpoint(policy_dir)[0]
    obs = registry.golden_observation((10, 7))
    out: dict[str, tuple[float, float]] = {}
    out["torchscript"] = torchscript_bench(policy, obs, n)
    for engine in (NumpyEngine(policy, (10, 7)), TorchEngine(policy, (10, 7))):
        engine.input[0] = obs
        for _ in range(300):
            engine.one()
        samples = []
        for _ in range(n):
            t = time.perf_counter_ns()
            engine.one()
            samples.append(time.perf_counter_ns() - t)
        out[engine.name] = pct(samples)
    return out


def torchscript_bench(policy: Any, obs: np.ndarray, n: int) -> tuple[float, float]:
    """The policy traced and frozen by TorchScript (the service does not use it: slower)."""
    import warnings

    import torch

    class Heads(torch.nn.Module):
        def __init__(self, policy: Any) -> None:
            super().__init__()
            self.policy = policy

        def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
            o = self.policy(x)
            return o.logits, o.value

    for p in policy.parameters():
        p.requires_grad_(False)
    x = torch.from_numpy(obs)[None]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # torch.jit is deprecated in favour of torch.export
        traced = torch.jit.freeze(torch.jit.trace(Heads(policy).eval(), x, check_trace=False))
    samples = []
    with torch.inference_mode():
        for _ in range(300):
            traced(x)
        for _ in range(n):
            t = time.perf_counter_ns()
            traced(x)
            samples.append(time.perf_counter_ns() - t)
    return pct(samples)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def start(kind: str, reg: Path) -> tuple[subprocess.Popen[bytes], int]:
    port = free_port()
    proc = subprocess.Popen(
        [sys.executable, "-c", SERVER, kind, str(port), str(reg)],
        cwd=ROOT,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    deadline = time.monotonic() + 60
    while True:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=0.5).close()
            return proc, port
        except OSError:
            if time.monotonic() > deadline or proc.poll() is not None:
                proc.kill()
                raise RuntimeError(f"{kind} server did not start") from None
            time.sleep(0.05)


async def _connection(
    port: int, request: bytes, until: float, lat: list[int], server_ms: list[float]
) -> None:
    reader, writer = await asyncio.open_connection("127.0.0.1", port)
    try:
        while time.perf_counter() < until:
            t = time.perf_counter_ns()
            writer.write(request)
            head = await reader.readuntil(b"\r\n\r\n")
            length = 0
            for line in head.split(b"\r\n"):
                if line[:15].lower() == b"content-length:":
                    length = int(line[15:])
            body = await reader.readexactly(length)
            lat.append(time.perf_counter_ns() - t)
            if not head.startswith(b"HTTP/1.1 200"):
                raise RuntimeError(head.decode() + body.decode())
            if b"server_time_ms" in body:
                server_ms.append(json.loads(body)["server_time_ms"])
    finally:
        writer.close()


async def load(port: int, body: bytes, connections: int, seconds: float) -> dict[str, Any]:
    request = (
        b"POST /decide HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\n"
        b"Content-Length: " + str(len(body)).encode() + b"\r\n\r\n" + body
    )
    warm: list[int] = []
    await _connection(port, request, time.perf_counter() + 0.5, warm, [])
    lat: list[int] = []
    server_ms: list[float] = []
    t0 = time.perf_counter()
    until = t0 + seconds
    await asyncio.gather(
        *[_connection(port, request, until, lat, server_ms) for _ in range(connections)]
    )
    elapsed = time.perf_counter() - t0
    p50, p99 = pct(lat)
    out: dict[str, Any] = {"p50_us": p50, "p99_us": p99, "rps": len(lat) / elapsed}
    if server_ms:
        s = np.asarray(server_ms) * 1000.0
        out["server_p50_us"] = float(np.percentile(s, 50))
        out["server_p99_us"] = float(np.percentile(s, 99))
    return out


def best(runs: list[dict[str, Any]]) -> dict[str, Any]:
    return min(runs, key=lambda r: r["p50_us"] / r["rps"])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=3.0, help="per HTTP measurement")
    parser.add_argument("--rounds", type=int, default=2, help="alternating rounds per server")
    parser.add_argument("--forward-n", type=int, default=5000)
    parser.add_argument("--algos", default="la-ppo,v-ppo", help="networks served over HTTP")
    parser.add_argument("--out", default=str(ROOT / "bench/results/decide-latency.md"))
    args = parser.parse_args()
    try:
        import uvloop

        uvloop.install()
    except ImportError:
        pass

    tmp = Path(tempfile.mkdtemp(prefix="decide-bench-"))
    forward = {}
    for algo in ("v-ppo", "la-ppo"):
        ckpt = make_checkpoint(tmp / algo, "intersection", algo=algo, seed=0)
        forward[algo] = forward_bench(ckpt, args.forward_n)
    kinds = ["floor", *[f"student {a}" for a in args.algos.split(",")]]
    regs = {}
    for kind in kinds[1:]:
        algo = kind.split()[1]
        ckpt = tmp / algo if (tmp / algo).exists() else make_checkpoint(tmp / algo, algo=algo)
        regs[kind] = tmp / f"registry-{algo}"
        registry.publish(ckpt, regs[kind], "intersection")
    obs = [[round(float(v), 4) for v in row] for row in registry.golden_observation((10, 7))]
    body = json.dumps({"scenario": "intersection", "observation": obs}).encode()

    servers = {k: start(k.split()[0], regs.get(k, tmp)) for k in kinds}
    results: dict[tuple[str, int], list[dict[str, Any]]] = {}
    try:
        for _ in range(args.rounds):
            for connections in (1, 16):
                for kind, (_, port) in servers.items():
                    r = asyncio.run(load(port, body, connections, args.seconds))
                    results.setdefault((kind, connections), []).append(r)
    finally:
        for proc, _ in servers.values():
            proc.terminate()
            proc.wait(10)
        shutil.rmtree(tmp, ignore_errors=True)

    load_avg = os.getloadavg()[0]
    lines = [
        "# Student service: decision latency",
        "",
        f"Command: `{' '.join(['python bench/decide_latency.py', *sys.argv[1:]])}`  ",
        f"Date: {datetime.now(UTC):%Y-%m-%d %H:%M} UTC  ",
        f"Machine: {platform.machine()}, {os.cpu_count()} CPUs, Python "
        f"{platform.python_version()}, load average {load_avg:.1f} at the end (shared; noisy)  ",
        "Served networks: la-ppo (ours: two encoders + attention fusion) and v-ppo (one encoder), "
        "hidden 128, 10 x 7 observation, 5 actions; one uvicorn worker "
        "(uvloop, httptools, access log off); client and servers on the same machine.",
        "",
        "In-process forward pass, one observation [us]:",
        "",
        "| network | numpy p50 / p99 (served) | torch eager p50 / p99 | TorchScript p50 / p99 | "
        "torch / numpy (p50) |",
        "|---|---|---|---|---|",
    ]
    for algo, f in forward.items():
        n, t, j = f["numpy"], f["torch"], f["torchscript"]
        lines.append(
            f"| {algo} | {n[0]:.1f} / {n[1]:.1f} | {t[0]:.1f} / {t[1]:.1f} | "
            f"{j[0]:.1f} / {j[1]:.1f} | {t[0] / n[0]:.1f}x |"
        )
    lines += [
        "",
        f"Loopback HTTP, keep-alive, POST /decide (best of {args.rounds} alternating rounds of "
        f"{args.seconds:g} s per server):",
        "",
        "| connections | server | p50 / p99 [us] | req/s | server time p50 / p99 [us] | "
        "p50 / floor | req/s floor / server |",
        "|---|---|---|---|---|---|---|",
    ]
    for connections in (1, 16):
        floor = best(results[("floor", connections)])
        for kind in kinds:
            r = best(results[(kind, connections)])
            server = (
                f"{r['server_p50_us']:.0f} / {r['server_p99_us']:.0f}"
                if "server_p50_us" in r
                else "-"
            )
            lines.append(
                f"| {connections} | {kind} | {r['p50_us']:.0f} / {r['p99_us']:.0f} | "
                f"{r['rps']:,.0f} | {server} | {r['p50_us'] / floor['p50_us']:.2f}x | "
                f"{floor['rps'] / r['rps']:.2f}x |"
            )
    table = "\n".join(lines)
    print(table)
    Path(args.out).write_text(table + "\n")


if __name__ == "__main__":
    main()
