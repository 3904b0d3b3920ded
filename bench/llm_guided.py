"""la-ppo on merge guided by a real local LLM (make llm-local) against the rule teacher, on the
same budget, seeds and settings.

    python bench/llm_guided.py --base-url http://127.0.0.1:8080/v1 --model local \
        [--steps 1600] [--rollout-steps 160] [--deadline 1200] [--prompt small]

Both runs: ``telldrive train --scenario merge --algo la-ppo`` with ``--steps``, ``--rollout-steps``,
``--set advice_deadline_s=<deadline>`` and the same seed; the teacher labels the first 10% of the
steps (one rollout with the defaults here). The LLM is asked one request at a time
(``TELLDRIVE_LLM_CONCURRENCY=1``), with the ``small`` prompt and ``max_tokens`` 24, so that a
135M-parameter model on 2 cores answers within the deadline. Reported: the share of guided
states labelled in time (``teacher_coverage``), the LLM's advice by source and its fallbacks,
each run's wall time, and each best checkpoint's greedy success on 50 held-out episodes (seeds
20000+k) with a 95% interval. Resumable: a finished run in ``--root`` is reused.
Writes bench/results/llm-guided.md.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from _report import header  # bench/ (the script's own folder)
from llm_teacher import add_llm_args  # bench/ (the script's own folder)

from telldrive.teachers.loop import wilson

EVAL_SEED = 20_000
EVAL_EPISODES = 50


def train(teacher: str, args: argparse.Namespace, out: Path) -> dict[str, Any]:
    done = out / "done.json"
    if done.exists():
        return dict(json.loads(done.read_text()))
    cmd = [
        sys.executable, "-m", "telldrive.cli", "train", "--scenario", "merge", "--algo", "la-ppo",
        "--teacher", teacher, "--steps", str(args.steps), "--seed", str(args.seed),
        "--rollout-steps", str(args.rollout_steps), "--eval-episodes", "20",
        "--set", f"advice_deadline_s={args.deadline}", "--out", str(out), "--no-progress",
    ]  # fmt: skip
    env = dict(os.environ)
    if teacher == "llm":
        cmd += ["--llm-base-url", args.base_url, "--llm-model", args.model]
        env.update(
            TELLDRIVE_LLM_PROMPT=args.prompt,
            TELLDRIVE_LLM_MAX_TOKENS=str(args.max_tokens),
            TELLDRIVE_LLM_CONCURRENCY="1",
            TELLDRIVE_LLM_TIMEOUT_S=str(args.timeout),
        )
    if out.exists():  # an interrupted run: resume it
        cmd = [*cmd[:4], "--resume", str(out), "--no-progress"]
    t0 = time.time()
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True)
    wall = time.time() - t0
    if proc.returncode != 0:
        raise SystemExit(f"{teacher} run failed ({proc.returncode}):\n{proc.stdout}\n{proc.stderr}")
    records = [json.loads(x) for x in (out / "log.jsonl").read_text().splitlines()]
    guided = [r for r in records if r.get("type") == "train" and r.get("teacher_coverage", 0) > 0]
    llm_line = next(
        (ln for ln in proc.stdout.splitlines() if ln.startswith("LLM teacher:")), "LLM teacher: -"
    )
    ev = subprocess.run(
        [sys.executable, "-m", "telldrive.cli", "eval", "--checkpoint",
         str(out / "checkpoints" / "best"), "--scenario", "merge", "--episodes",
         str(EVAL_EPISODES), "--seed", str(EVAL_SEED), "--json", "--no-progress"],
        capture_output=True, text=True, check=True,
    )  # fmt: skip
    row = {
        "teacher": teacher,
        "command": " ".join(cmd[2:]),
        "wall_s": wall,
        "coverage": [r["teacher_coverage"] for r in guided],
        "misses": guided[-1]["teacher_misses"] if guided else None,
        "llm": llm_line.removeprefix("LLM teacher:").strip(),
        "best_eval": max(
            (r["success_rate"] for r in records if r.get("type") == "eval"), default=None
        ),
        "held_out": json.loads(ev.stdout)[0],
        "load": os.getloadavg()[0],
    }
    done.write_text(json.dumps(row, indent=2))
    return row


def report(rows: list[dict[str, Any]], args: argparse.Namespace) -> str:
    lines = [
        "# la-ppo on merge guided by a real local LLM vs the rule teacher",
        "",
        *header(),
        f"LLM: {args.base_url}, model `{args.model}`, prompt {args.prompt}, max_tokens "
        f"{args.max_tokens}, one request at a time, timeout {args.timeout:g} s per attempt",
        f"Budget: {args.steps} steps, rollouts of {args.rollout_steps}, seed {args.seed}; the "
        f"teacher labels the first 10% of the steps, within {args.deadline:g} s per rollout.",
        f"Held-out: {EVAL_EPISODES} episodes, seeds {EVAL_SEED}+k, greedy, the best checkpoint.",
        "",
        "| teacher | guided states labelled in time | LLM advice | best eval (20 ep) | held-out "
        "success | crash | wall | 1-min load at the end |",
        "|---|---|---|---:|---|---:|---:|---:|",
    ]
    for r in rows:
        h = r["held_out"]
        k = round(h["success_rate"] * EVAL_EPISODES)
        low, high = wilson(k, EVAL_EPISODES)
        cov = ", ".join(f"{c:.0%}" for c in r["coverage"]) or "-"
        llm = r["llm"] if r["teacher"] == "llm" else "-"
        lines.append(
            f"| {r['teacher']} | {cov} | {llm} | {r['best_eval']:.0%} | {k / EVAL_EPISODES:.0%} "
            f"[{low:.0%}, {high:.0%}] | {h['crash_rate']:.0%} | {r['wall_s']:.0f} s "
            f"| {r['load']:.1f} |"
        )
    return "\n".join(lines) + "\n"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    add_llm_args(ap)
    ap.add_argument("--steps", type=int, default=1600)
    ap.add_argument("--rollout-steps", type=int, default=160)
    ap.add_argument("--deadline", type=float, default=1200.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--root", default="runs/llm-guided")
    ap.add_argument("--out", default="bench/results/llm-guided.md")
    args = ap.parse_args()
    root = Path(args.root)
    root.mkdir(parents=True, exist_ok=True)
    rows = [train(t, args, root / t) for t in ("llm", "rule")]
    Path(args.out).write_text(report(rows, args))
    print(Path(args.out).read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
