"""Student service benchmark: forward pass, server time, loopback HTTP against the framework floor.

- in-process forward p50/p99 of one observation, per engine (numpy: the service default, the
  call it serves, ``values()``; torch eager under inference_mode with one thread; TorchScript),
  for v-ppo and la-ppo networks (random weights cost the same as trained ones);
- server time (the handler's own ``server_time_ms``: parse, model, reply) p50/p99;
- loopback HTTP p50/p99 and requests/s at 1 and 16 keep-alive connections, against real
  uvicorn processes (one worker, uvloop + httptools, access log off), and in the same run the
  same measurement against two trivial FastAPI endpoints that return a constant (the reply of
  a real decision, as bytes), both sent the same /decide body:
    floor        ``async def floor() -> Response``: the body is not read (the framework's
                 routing and reply, nothing else);
    floor+parse  ``async def floor(body: DecideBody) -> Response``, DecideBody a pydantic model
                 of the same fields: what FastAPI does for a normal endpoint with a JSON body
                 (read, json.loads, validate);
  rounds interleave every server (in a rotating order) for each connection count; the table
  gives the median over rounds of each number and of the per-round ratio to each floor.

The load generator is a minimal asyncio HTTP/1.1 client (pre-built request bytes, one
connection per task, replies parsed after the clock stops) so that the client, which shares
the machine, costs as little as possible and the same for every server.

    .venv/bin/python bench/decide_latency.py --seconds 2 --rounds 5

Prints a table and writes bench/results/decide-latency.md (command, date, machine, table).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from _report import header  # bench/ (the script's own folder)  # noqa: E402

from services.student.decisions import decide_json  # noqa: E402
from services.student.engine import TorchEngine  # noqa: E402
from services.student.fast.engine import NumpyEngine  # noqa: E402
from services.student.metrics import StudentMetrics  # noqa: E402
from services.student.serving import ModelSet  # noqa: E402
from services.student.settings import Settings  # noqa: E402
from telldrive import registry  # noqa: E402
from telldrive.driving.observation import observation_shape  # noqa: E402
from telldrive.testing import free_port  # noqa: E402
from tests.services.student.helpers import make_checkpoint  # noqa: E402

SERVER = textwrap.dedent(
    """
    import sys, uvicorn
    from fastapi import FastAPI, Response
    from pydantic import BaseModel
    kind, port = sys.argv[1], int(sys.argv[2])
    if kind.startswith("floor"):
        app = FastAPI()
        reply = sys.argv[3].encode()  # a real /decide reply, as a constant

        class DecideBody(BaseModel):
            scenario: str
            observation: list[list[float]]
            deterministic: bool = True

        if kind == "floor":
            @app.post("/decide")
            async def floor() -> Response:
                return Response(reply, media_type="application/json")
        else:
            @app.post("/decide")
            async def floor_parse(body: DecideBody) -> Response:
                return Response(reply, media_type="application/json")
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
    policy, _, spec, _, _ = load_checkpoint(policy_dir)
    shape = spec.shape  # the default layout: [18, 7]
    obs = registry.golden_observation(shape)
    out: dict[str, tuple[float, float]] = {}
    out["torchscript"] = torchscript_bench(policy, obs, n)
    for engine in (NumpyEngine(policy, shape), TorchEngine(policy, shape)):
        engine.input[0] = obs
        call = engine.values  # what the service calls per decision
        for _ in range(300):
            call()
        samples = []
        for _ in range(n):
            t = time.perf_counter_ns()
            call()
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


def start(kind: str, arg: str) -> tuple[subprocess.Popen[bytes], int]:
    port = free_port()
    proc = subprocess.Popen(
        [sys.executable, "-c", SERVER, kind, str(port), arg],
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
    port: int, request: bytes, until: float, lat: list[int], bodies: list[bytes]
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
            bodies.append(body)  # parsed after the clock stops
    finally:
        writer.close()


async def load(port: int, body: bytes, connections: int, seconds: float) -> dict[str, Any]:
    request = (
        b"POST /decide HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\n"
        b"Content-Length: " + str(len(body)).encode() + b"\r\n\r\n" + body
    )
    await _connection(port, request, time.perf_counter() + 0.3, [], [])  # warm-up
    lat: list[int] = []
    bodies: list[bytes] = []
    t0 = time.perf_counter()
    until = t0 + seconds
    await asyncio.gather(
        *[_connection(port, request, until, lat, bodies) for _ in range(connections)]
    )
    elapsed = time.perf_counter() - t0
    p50, p99 = pct(lat)
    out: dict[str, Any] = {"p50_us": p50, "p99_us": p99, "rps": len(lat) / elapsed}
    server_ms = [json.loads(b)["server_time_ms"] for b in bodies]
    if server_ms:
        s = np.asarray(server_ms) * 1000.0
        out["server_p50_us"] = float(np.percentile(s, 50))
        out["server_p99_us"] = float(np.percentile(s, 99))
    return out


def median(values: list[float]) -> float:
    return float(np.median(values))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=2.0, help="per HTTP measurement")
    parser.add_argument("--rounds", type=int, default=5, help="interleaved rounds per server")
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
    floors = ["floor", "floor+parse"]
    students = [f"student {a}" for a in args.algos.split(",")]
    kinds = floors + students
    args_of: dict[str, str] = {}
    for kind in students:
        algo = kind.split()[1]
        ckpt = tmp / algo if (tmp / algo).exists() else make_checkpoint(tmp / algo, algo=algo)
        args_of[kind] = str(tmp / f"registry-{algo}")
        registry.publish(ckpt, Path(args_of[kind]), "intersection")
    shape = observation_shape("intersection")  # what the helper's checkpoints take
    obs = [[round(float(v), 4) for v in row] for row in registry.golden_observation(shape)]
    body = json.dumps({"scenario": "intersection", "observation": obs}).encode()
    # the floors answer with a real reply of the first student, as a constant
    models = ModelSet(Settings(registry=args_of[students[0]], scenarios=["intersection"]))
    models.sync()
    reply = decide_json(models, StudentMetrics(), body, time.perf_counter()).decode()
    for kind in floors:
        args_of[kind] = reply

    servers = {k: start(k.split()[0], args_of[k]) for k in kinds}
    results: dict[tuple[str, int], list[dict[str, Any]]] = {}
    loads = [os.getloadavg()[0]]
    try:
        for round_ in range(args.rounds):
            for connections in (1, 16):
                order = kinds[round_ % len(kinds) :] + kinds[: round_ % len(kinds)]
                for kind in order:
                    port = servers[kind][1]
                    r = asyncio.run(load(port, body, connections, args.seconds))
                    if not kind.startswith("student"):
                        r.pop("server_p50_us", None), r.pop("server_p99_us", None)
                    results.setdefault((kind, connections), []).append(r)
            loads.append(os.getloadavg()[0])
    finally:
        for proc, _ in servers.values():
            proc.terminate()
            proc.wait(10)
        shutil.rmtree(tmp, ignore_errors=True)

    lines = [
        "# Student service: decision latency",
        "",
        *header("  "),
        f"Load average (1 min) {min(loads):.1f}-{max(loads):.1f} "
        "during the run (shared with other jobs; noisy)  ",
        "Served networks: la-ppo (ours: two encoders + attention fusion) and v-ppo (one encoder), "
        f"hidden 128, {shape[0]} x {shape[1]} observation (the default layout), 5 actions; one "
        "uvicorn worker per server "
        "(uvloop, httptools, access log off); client and servers on the same machine.",
        "",
        "In-process forward pass, one observation [us] (tight loop, warm caches):",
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
        f"Loopback HTTP, keep-alive, POST /decide ({len(body)}-byte body, {len(reply)}-byte reply; "
        f"medians of {args.rounds} interleaved rounds of {args.seconds:g} s per server; the ratios "
        "are medians of the per-round ratios):",
        "",
        "| connections | server | p50 / p99 [us] | req/s | server time p50 / p99 [us] | "
        "p50 / floor (rounds: min-max) | p50 / floor+parse | req/s floor / server |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for connections in (1, 16):
        floor = results[("floor", connections)]
        parse_floor = results[("floor+parse", connections)]
        for kind in kinds:
            runs = results[(kind, connections)]
            server = (
                f"{median([r['server_p50_us'] for r in runs]):.0f} / "
                f"{median([r['server_p99_us'] for r in runs]):.0f}"
                if "server_p50_us" in runs[0]
                else "-"
            )
            ratios = [r["p50_us"] / f["p50_us"] for r, f in zip(runs, floor, strict=True)]
            ratio_parse = median(
                [r["p50_us"] / f["p50_us"] for r, f in zip(runs, parse_floor, strict=True)]
            )
            rps_ratio = median([f["rps"] / r["rps"] for r, f in zip(runs, floor, strict=True)])
            lines.append(
                f"| {connections} | {kind} | {median([r['p50_us'] for r in runs]):.0f} / "
                f"{median([r['p99_us'] for r in runs]):.0f} | "
                f"{median([r['rps'] for r in runs]):,.0f} | {server} | {median(ratios):.2f}x "
                f"({min(ratios):.2f}-{max(ratios):.2f}) | {ratio_parse:.2f}x | {rps_ratio:.2f}x |"
            )
    table = "\n".join(lines)
    print(table)
    Path(args.out).write_text(table + "\n")


if __name__ == "__main__":
    main()
