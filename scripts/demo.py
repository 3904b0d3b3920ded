"""The end-to-end demo (``make demo``): a student that learns to drive, served.

``telldrive up`` in the background (its own data dir, without the bundled students, so that
what it serves is what this demo trains), then la-ppo on merge through the trainer service,
guided by the teacher service over its Redis queue for the first 10% of the steps. Then, on the
same 50 held-out seeds (40000+k): the trained student against the untrained policy (the same
network at its initial weights) and the rule teacher, with 95% intervals; a ``POST /decide``
to the student service serving the published checkpoint; the video of the run's best
checkpoint; the dashboard's URL. Then a clean shutdown (``--keep``: keep the stack up until
Ctrl-C).

    python scripts/demo.py [--data-dir telldrive-data/demo] [--steps 1600] [--keep]
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import contextlib
import json
import multiprocessing as mp
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import httpx

from telldrive.cli.up import free_port_block, ports
from telldrive.schemas import (
    DecideRequest,
    DecideResponse,
    ModelsResponse,
    RunRequest,
    RunView,
    Video,
)

SCENARIO = "merge"
EVAL_SEED = 40_000  # none the run used: its evaluations (10000+k), lesson validation (20000+k)
EVAL_EPISODES = 50


def pick_ports() -> tuple[int, int]:
    """The documented ports when free, else a free block."""
    try:
        return free_port_block(prefer_defaults=True)
    except RuntimeError:
        raise SystemExit("error: no free ports") from None


def observation(seed: int, ego_state: bool) -> list[Any]:
    """A merge observation in the served model's layout."""
    from telldrive.driving import make_env

    env = make_env(SCENARIO, {"ego_state": ego_state}, seed=seed)
    obs, _ = env.reset(seed=seed)
    env.close()
    return [[float(v) for v in row] for row in obs]


def compare(checkpoint: Path) -> list[tuple[str, Any]]:
    """The trained student, the untrained policy and the rule teacher on the same seeds."""
    import torch

    from telldrive.evaluation import MAX_BATCH, policy_chooser, run_episodes, summarize
    from telldrive.rl import load_checkpoint
    from telldrive.rl.networks import StudentPolicy

    trained, cfg, spec, _, _ = load_checkpoint(checkpoint)
    hit = cfg.seeds_overlapping(range(EVAL_SEED, EVAL_SEED + EVAL_EPISODES))
    if hit is not None:
        raise SystemExit(f"demo: test seeds {EVAL_SEED}+k overlap the run's {hit[0]}")
    torch.manual_seed(cfg.seed)  # the trainer's own initialization: the policy before learning
    obs_dim = int(torch.tensor(spec.shape).prod())
    untrained = StudentPolicy(
        obs_dim, len(spec.action_names), cfg.algo, cfg.hidden, cfg.heads, cfg.critic
    )
    # the rule teacher on the other core meanwhile (the stack is idle now); each policy's 50
    # episodes are simulated as one batch (the same episodes as one by one, faster)
    with cf.ProcessPoolExecutor(1, mp_context=mp.get_context("fork")) as pool:
        rule = pool.submit(rule_episodes, cfg.env_config)
        rows = []
        for name, policy in (
            ("la-ppo student (trained)", trained),
            ("untrained policy", untrained),
        ):
            choose = policy_chooser(policy.eval())
            results = list(
                run_episodes(
                    SCENARIO, choose, EVAL_EPISODES, EVAL_SEED, cfg.env_config, batch=MAX_BATCH
                )
            )
            rows.append((name, summarize(SCENARIO, name, EVAL_SEED, results)))
        rows.append(("rule teacher", rule.result()))
    return rows


def rule_episodes(env_config: dict[str, Any]) -> Any:
    from telldrive.evaluation import MAX_BATCH, make_chooser, run_episodes, summarize

    choose, _ = make_chooser("rule", EVAL_SEED)
    run = run_episodes(SCENARIO, choose, EVAL_EPISODES, EVAL_SEED, env_config, batch=MAX_BATCH)
    results = list(run)
    return summarize(SCENARIO, "rule", EVAL_SEED, results)


def print_comparison(rows: list[tuple[str, Any]]) -> None:
    from telldrive.teachers.loop import wilson

    print(f"   {SCENARIO}, {EVAL_EPISODES} episodes on seeds {EVAL_SEED}+k, greedy:")
    for name, summary in rows:
        k = round(summary.success_rate * summary.episodes)
        low, high = wilson(k, summary.episodes)
        print(
            f"   {name:26s} success {summary.success_rate:5.0%} [{low:.0%}, {high:.0%}]  "
            f"crash {summary.crash_rate:4.0%}  return {summary.mean_return:5.2f}",
            flush=True,
        )


def main() -> int:
    t_start = time.monotonic()
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    ap.add_argument("--data-dir", default="telldrive-data/demo")
    ap.add_argument("--steps", type=int, default=1600)
    ap.add_argument("--timeout", type=float, default=600.0)
    ap.add_argument("--keep", action="store_true", help="keep the stack up until Ctrl-C")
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
             "--base-port", str(base), "--redis-port", str(redis_port), "--no-students"],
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

        run_request = RunRequest(
            scenario=SCENARIO,
            algo="la-ppo",
            teacher="remote",  # the teacher service answers over its Redis Streams queue
            steps=args.steps,
            eval_every=1600,
        )
        body = run_request.model_dump(mode="json", exclude_defaults=True)
        print(f"== POST {urls['trainer']}/runs {json.dumps(body)}", flush=True)
        r = httpx.post(f"{urls['trainer']}/runs", json=body, headers=headers)
        r.raise_for_status()
        run_id = RunView.model_validate_json(r.content).id
        last = -1
        while True:
            run = RunView.model_validate_json(httpx.get(f"{urls['trainer']}/runs/{run_id}").content)
            done = run.progress.steps_done if run.progress is not None else 0
            if done != last:
                ev = run.progress.latest_eval if run.progress is not None else None
                seen = "" if not ev else f", last evaluation: success {ev['success_rate']:.0%}"
                print(f"   run {run_id}: {run.status}, {done}/{args.steps} steps{seen}", flush=True)
                last = done
            if run.status not in ("queued", "running"):
                break
            if time.monotonic() > deadline:
                print("error: the training run did not finish in time", file=sys.stderr)
                return 1
            time.sleep(1.0)
        if run.status != "finished" or run.progress is None:
            print(f"error: run {run.status}: {run.error}", file=sys.stderr)
            return 1
        version = run.progress.published_version
        print(
            f"   finished in {time.monotonic() - t_start:.0f} s; "
            + (
                f"best checkpoint published as {SCENARIO} v{version}"
                if version is not None
                else "not published (the served version scored at least as well)"
            ),
            flush=True,
        )

        print("== the student against the untrained policy and the rule teacher", flush=True)
        print_comparison(compare(Path(run.out) / "checkpoints" / "best"))

        print(f"== POST {urls['student']}/decide", flush=True)
        for _ in range(50):  # the student hot-reloads the published version
            listing = httpx.get(f"{urls['student']}/models").content
            models = ModelsResponse.model_validate_json(listing).models
            served = next((m for m in models if m.scenario == SCENARIO), None)
            ego_state = served is None or served.ego_state is not False
            ask = DecideRequest(scenario=SCENARIO, observation=observation(EVAL_SEED, ego_state))
            answer = httpx.post(
                f"{urls['student']}/decide", json=ask.model_dump(mode="json", exclude_none=True)
            )
            if answer.status_code == 200:
                break
            time.sleep(0.2)
        if answer.status_code != 200:
            print(f"error: /decide answered {answer.status_code}: {answer.text}", file=sys.stderr)
            return 1
        decision = DecideResponse.model_validate_json(answer.content)
        probs = sorted(decision.probabilities.values(), reverse=True)
        print(json.dumps(answer.json(), indent=2))
        print(
            f"   chosen: {decision.action_name} with p = {probs[0]:.2f}, "
            f"{probs[0] - probs[1]:.2f} above the next action (model v{decision.model_version})",
            flush=True,
        )

        listed = httpx.get(f"{urls['trainer']}/runs/{run_id}/videos").json()
        videos = [Video.model_validate(v) for v in listed]
        if videos:
            path = Path(run.out) / "videos" / videos[0].name
            print(f"== recorded episode of the best checkpoint: {path}", flush=True)
            print(f"   (also GET {urls['trainer']}{videos[0].url})", flush=True)
        else:
            print("== no video was recorded (see the run's log.jsonl)", flush=True)
        print(f"== dashboard: {urls['dashboard']}/", flush=True)
        print(f"== demo done in {time.monotonic() - t_start:.0f} s", flush=True)
        code = 0
        if args.keep:
            print("   the stack stays up; Ctrl-C stops it", flush=True)
            with contextlib.suppress(KeyboardInterrupt):
                up.wait()
        else:
            print(
                f"   (the stack stops now: `telldrive up --data-dir {data}` serves it again, "
                "or run the demo with --keep)",
                flush=True,
            )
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
