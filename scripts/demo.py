"""The end-to-end demo (``make demo``): ``telldrive up`` in the background, a short training run
on intersection through the trainer service, one ``POST /decide`` to the student serving the
checkpoint that run published, then a clean shutdown.

    python scripts/demo.py [--data-dir telldrive-data/demo] [--steps 120]
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import httpx

from telldrive.cli_up import free_port_block, ports


def pick_ports() -> tuple[int, int]:
    """The documented ports when free, else a free block."""
    try:
        return free_port_block(prefer_defaults=True)
    except RuntimeError:
        raise SystemExit("error: no free ports") from None


def observation(ego_state: bool) -> list[Any]:
    """An intersection observation in the served model's layout (a model published before
    ego_state was the default takes the Kinematics rows alone)."""
    from telldrive.driving import make_env

    env = make_env("intersection", {"ego_state": ego_state}, seed=0)
    obs, _ = env.reset(seed=0)
    env.close()
    return [[float(v) for v in row] for row in obs]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    ap.add_argument("--data-dir", default="telldrive-data/demo")
    ap.add_argument("--steps", type=int, default=120)
    ap.add_argument("--timeout", type=float, default=300.0)
    args = ap.parse_args()

    base, redis_port = pick_ports()
    urls = {n: f"http://127.0.0.1:{p}" for n, p in ports(base).items()}
    token = os.environ.get("TELLDRIVE_API_TOKEN")
    headers = {"Authorization": f"Bearer {token}"} if token else {}
    data = Path(args.data_dir)
    data.mkdir(parents=True, exist_ok=True)
    log_path = data / "up.log"
    print(f"== telldrive up (data in {data}, log {log_path})", flush=True)
    with log_path.open("wb") as log:
        up = subprocess.Popen(
            [sys.executable, "-m", "telldrive.cli", "up", "--data-dir", str(data),
             "--base-port", str(base), "--redis-port", str(redis_port)],
            stdout=log, stderr=subprocess.STDOUT,
        )  # fmt: skip
    code = 1
    try:
        deadline = time.monotonic() + args.timeout
        while "ready" not in log_path.read_text():
            if up.poll() is not None or time.monotonic() > deadline:
                print(log_path.read_text(), file=sys.stderr)
                return 1
            time.sleep(0.2)
        print(log_path.read_text().strip(), flush=True)

        run_request = {
            "scenario": "intersection",
            "algo": "la-ppo",
            "teacher": "remote",  # the teacher service answers over its Redis Streams queue
            "steps": args.steps,
            "rollout_steps": 60,
            "batch_size": 32,
            "epochs": 2,
            "eval_every": 60,
            "eval_episodes": 1,
            "num_envs": 1,
        }
        print(f"== POST {urls['trainer']}/runs {json.dumps(run_request)}", flush=True)
        r = httpx.post(f"{urls['trainer']}/runs", json=run_request, headers=headers)
        r.raise_for_status()
        run_id = r.json()["id"]
        last = -1
        while True:
            run = httpx.get(f"{urls['trainer']}/runs/{run_id}").json()
            done = (run.get("progress") or {}).get("steps_done", 0)
            if done != last:
                print(f"   run {run_id}: {run['status']}, {done}/{args.steps} steps", flush=True)
                last = done
            if run["status"] not in ("queued", "running"):
                break
            if time.monotonic() > deadline:
                print("error: the training run did not finish in time", file=sys.stderr)
                return 1
            time.sleep(1.0)
        if run["status"] != "finished":
            print(f"error: run {run['status']}: {run.get('error')}", file=sys.stderr)
            return 1
        progress = run["progress"]
        ev = progress["latest_eval"] or {}
        print(
            f"   finished: eval success {ev.get('success_rate')}, return "
            f"{ev.get('mean_return')}, "
            + (
                f"published version {progress['published_version']}"
                if progress["published_version"] is not None
                else "not published (the served version scored at least as well)"
            )
        )

        print(f"== POST {urls['student']}/decide", flush=True)
        for _ in range(50):  # the student hot-reloads the published version
            models = httpx.get(f"{urls['student']}/models").json()["models"]
            served = next((m for m in models if m["scenario"] == "intersection"), {})
            ego_state = served.get("ego_state") is not False
            body = {"scenario": "intersection", "observation": observation(ego_state)}
            answer = httpx.post(f"{urls['student']}/decide", json=body)
            if answer.status_code == 200:
                break
            time.sleep(0.2)
        print(json.dumps(answer.json(), indent=2))
        code = 0 if answer.status_code == 200 else 1
    finally:
        print("== stopping telldrive up", flush=True)
        up.send_signal(signal.SIGTERM)
        try:
            up.wait(90)
        except subprocess.TimeoutExpired:
            up.kill()
            up.wait()
    return code


if __name__ == "__main__":
    sys.exit(main())
