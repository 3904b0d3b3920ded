"""The trainer's wall time end to end, this tree against a base commit, one after the other.

    python bench/train_wall.py --base f4d556e --steps 100000 --out bench/results/train-wall.md

Runs ``telldrive train --scenario intersection --algo la-ppo --steps N --seed S`` (every other
setting the default: 16 envs, teacher-guided for the first 10%, the default observation,
evaluations as configured) in this checkout, then in a git worktree of ``--base`` (the same
venv, ``PYTHONPATH`` pointing at the worktree), and reports each run's wall time, its steps/s
and its update share (``learn_share`` of the last training record). Nothing else should run
on the machine meanwhile: the two runs are compared by wall time. The run directories go to
a temporary folder and are deleted; the logs' last records are kept in the report.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from _report import header  # bench/ (the script's own folder)

ROOT = Path(__file__).resolve().parent.parent


def run(tree: Path, steps: int, seed: int, out: Path) -> dict[str, Any]:
    cmd = [
        sys.executable, "-m", "telldrive.cli", "train", "--scenario", "intersection",
        "--algo", "la-ppo", "--steps", str(steps), "--seed", str(seed), "--no-progress",
        "--out", str(out),
    ]  # fmt: skip
    env = {**os.environ, "PYTHONPATH": str(tree)}
    t0 = time.perf_counter()
    subprocess.run(cmd, cwd=tree, env=env, check=True, stdout=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    train = [r for r in map(json.loads, (out / "log.jsonl").read_text().splitlines())]
    last = [r for r in train if r.get("type") == "train"][-1]
    evals = [r for r in train if r.get("type") == "eval"]
    return {
        "log": [_untimed(r) for r in train],
        "wall_s": wall,
        "sps": steps / wall,
        "learn_share": last.get("learn_share", float("nan")),
        "last_eval": evals[-1]["success_rate"] if evals else float("nan"),
    }


#: the log fields that hold times (they differ between any two runs)
TIMED = {"sps", "learn_share", "decision_ms", "seconds"}


def _untimed(record: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in record.items() if k not in TIMED}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--base", required=True, help="the commit to compare with")
    ap.add_argument("--steps", type=int, default=100_000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=ROOT / "bench/results/train-wall.md")
    args = ap.parse_args()
    head = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True
    ).stdout.strip()
    with tempfile.TemporaryDirectory() as tmp:
        base_tree = Path(tmp) / "base"
        subprocess.run(
            ["git", "worktree", "add", "--detach", "-q", str(base_tree), args.base],
            cwd=ROOT,
            check=True,
        )
        try:
            rows = {
                f"this tree ({head})": run(ROOT, args.steps, args.seed, Path(tmp) / "new"),
                f"base {args.base}": run(base_tree, args.steps, args.seed, Path(tmp) / "old"),
            }
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(base_tree)], cwd=ROOT)
    new, old = rows.values()
    lines = [
        "# Trainer wall time, end to end",
        "",
        *header("  "),
        "",
        f"`telldrive train --scenario intersection --algo la-ppo --steps {args.steps} "
        f"--seed {args.seed}`, the defaults otherwise, run in this tree and then in a worktree "
        "of the base commit, nothing else running.",
        "",
        "| tree | wall s | steps/s | update share | last curve evaluation |",
        "|---|---:|---:|---:|---:|",
    ]
    for name, r in rows.items():
        lines.append(
            f"| {name} | {r['wall_s']:.0f} | {r['sps']:.0f} | {r['learn_share']:.0%} | "
            f"{r['last_eval']:.0%} |"
        )
    same = new["log"] == old["log"]
    lines += [
        "",
        f"Speed-up: {old['wall_s'] / new['wall_s']:.2f}x.",
        "",
        f"Training logs ({len(new['log'])} and {len(old['log'])} records, the timing fields "
        f"{', '.join(sorted(TIMED))} left out): {'the same' if same else 'DIFFERENT'}.",
        "",
    ]
    args.out.write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
