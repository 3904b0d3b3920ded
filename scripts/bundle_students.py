"""Train, evaluate and bundle the students that ship with the package (``telldrive/students/``).

For each scenario: ``telldrive train`` (la-ppo, the rule teacher, the project's defaults but
the budget and the evaluation episodes below), then the best checkpoint evaluated greedily on
100 episodes of seeds that neither training nor checkpoint selection used (50000 + k), then its
weights and meta.json copied into ``telldrive/students/<scenario>/`` with a record of the
command, commit, seed and measured success (95% Wilson interval) in ``students.json``.

    python scripts/bundle_students.py [--scenarios merge,highway,intersection]

Resumable: a finished training run in ``--root`` is reused, an interrupted one resumed.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from telldrive.registry import checkpoint_score

ROOT = Path(__file__).resolve().parents[1]
DEST = ROOT / "telldrive" / "students"
EVAL_SEED = 50_000
EVAL_EPISODES = 100
#: training budget per scenario (env steps), chosen from bench/results/learning-ego.md
STEPS = {"merge": 9_600, "highway": 16_000, "intersection": 100_000}
TARGET = {"merge": 0.9, "highway": 0.9, "intersection": 0.7}
#: checkpoint selection: the run's evaluations, every EVAL_EVERY steps on SELECT_EPISODES
#: episodes (seeds 10000+k). The intersection's outcomes vary more, so it selects on 50.
SELECT_EPISODES = {"merge": 20, "highway": 20, "intersection": 50}
EVAL_EVERY = {"merge": 500, "highway": 500, "intersection": 5000}
#: training seeds; with several, the run whose best checkpoint scored highest on the selection
#: episodes is bundled (the held-out episodes are evaluated for that one only)
SEEDS = {"merge": [0], "highway": [0], "intersection": [0]}
#: beyond the defaults (``--set`` values), and the run folder in --root for another
#: configuration. Intersection, on the 100 held-out episodes (the rule teacher drives 84% of
#: them), four 3e4-step configurations stayed under the 70% target: 61% (seed 0, selected on 20
#: episodes every 500 steps), 64% (the teacher's KL bound for half of the steps), 64% (seeds 0
#: and 1, selected on 50 every 2000; 80% on those 50) and 60% (the bound for the whole run).
#: At 1e5 steps (the paper's budget; 44 min of rollouts and updates here, in two sittings) the
#: best checkpoint reaches 73%.
EXTRA: dict[str, list[str]] = {}
RUN_NAME: dict[str, str] = {"intersection": "intersection-1e5"}


def wilson(k: int, n: int) -> tuple[float, float]:
    from telldrive.teachers.loop import wilson as w

    return w(k, n)


def commit() -> str:
    out = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True
    )
    return out.stdout.strip() or "unknown"


def train(scenario: str, seed: int, run: Path) -> list[str]:
    cmd = [
        "telldrive", "train", "--scenario", scenario, "--algo", "la-ppo", "--teacher", "rule",
        "--steps", str(STEPS[scenario]), "--seed", str(seed),
        "--eval-episodes", str(SELECT_EPISODES[scenario]),
        "--eval-every", str(EVAL_EVERY[scenario]), "--out", str(run), "--no-progress",
        *EXTRA.get(scenario, []),
    ]  # fmt: skip
    log = run / "log.jsonl"
    done = log.exists() and any(
        json.loads(x).get("step", 0) >= STEPS[scenario] and json.loads(x).get("type") == "eval"
        for x in log.read_text().splitlines()
    )
    if not done:
        args = cmd[1:] if not log.exists() else ["train", "--resume", str(run), "--no-progress"]
        subprocess.run([sys.executable, "-m", "telldrive.cli", *args], cwd=ROOT, check=True)
    return cmd


def evaluate(checkpoint: Path, scenario: str) -> dict[str, Any]:
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "telldrive.cli",
            "eval",
            "--checkpoint",
            str(checkpoint),
            "--scenario",
            scenario,
            "--episodes",
            str(EVAL_EPISODES),
            "--seed",
            str(EVAL_SEED),
            "--json",
            "--no-progress",
        ],
        cwd=ROOT,
        check=True,
        capture_output=True,
        text=True,
    )
    row: dict[str, Any] = json.loads(out.stdout)[0]
    return row


def weights_only(src: Path, dest: Path) -> None:
    """The checkpoint's policy weights (no Adam state, no teacher-label buffer) and its
    meta.json (without the in-process loop's memory file it names): a few hundred KB."""
    from safetensors.torch import load_file, save_file

    tensors = load_file(str(src / "model.safetensors"))
    save_file(
        {k: v for k, v in tensors.items() if k.startswith("policy.")},
        str(dest / "model.safetensors"),
    )
    meta = json.loads((src / "meta.json").read_text())
    meta.get("state", {}).pop("memory_snapshot", None)
    (dest / "meta.json").write_text(json.dumps(meta, indent=2) + "\n")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    ap.add_argument("--scenarios", default="merge,highway,intersection")
    ap.add_argument("--root", default="runs/students")
    args = ap.parse_args()
    root = Path(args.root)
    root.mkdir(parents=True, exist_ok=True)
    record_path = DEST / "students.json"
    records = json.loads(record_path.read_text()) if record_path.exists() else {}
    for scenario in args.scenarios.split(","):
        t0 = time.time()
        runs = []
        for seed in SEEDS[scenario]:
            name = RUN_NAME.get(scenario, scenario)
            run = root / (name if seed == 0 else f"{name}-seed{seed}")
            cmd = train(scenario, seed, run)
            score, _ = checkpoint_score(run / "checkpoints" / "best")
            print(f"{scenario} seed {seed}: best checkpoint {score} on the selection episodes")
            runs.append((score.success_rate if score else -1.0, -seed, seed, run, cmd))
        _, _, seed, run, cmd = max(runs)
        best = run / "checkpoints" / "best"
        row = evaluate(best, scenario)
        k = round(row["success_rate"] * EVAL_EPISODES)
        low, high = wilson(k, EVAL_EPISODES)
        meta = json.loads((best / "meta.json").read_text())
        log = [json.loads(x) for x in (run / "log.jsonl").read_text().splitlines()]
        evals = [r["step"] for r in log if r.get("type") == "eval"]
        best_rate = max(r["success_rate"] for r in log if r.get("type") == "eval")
        rec = {
            "scenario": scenario,
            "command": " ".join(cmd),
            "commit": commit(),
            "seed": seed,
            "steps": STEPS[scenario],
            "checkpoint_step": meta.get("state", {}).get("global_step"),
            "selection": f"best of the run's {len(evals)} evaluations "
            f"({SELECT_EPISODES[scenario]} episodes each, seeds 10000+k; --eval-every "
            f"{EVAL_EVERY[scenario]}: at the end of the first rollout past each, steps "
            + (
                ", ".join(map(str, evals))
                if len(evals) <= 3
                else f"{evals[0]}, {evals[1]}, ..., {evals[-1]}"
            )
            + f"); {best_rate:.0%} there"
            + (
                f"; of seeds {', '.join(map(str, SEEDS[scenario]))}, the run whose best scored "
                "highest there"
                if len(SEEDS[scenario]) > 1
                else ""
            ),
            "eval": f"{EVAL_EPISODES} episodes, seeds {EVAL_SEED}+k, greedy",
            "success_rate": row["success_rate"],
            "success_ci95": [round(low, 3), round(high, 3)],
            "crash_rate": row["crash_rate"],
            "mean_return": row["mean_return"],
            "target": TARGET[scenario],
            "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
            "wall_s": round(time.time() - t0),
        }
        print(json.dumps(rec), flush=True)
        if row["success_rate"] < TARGET[scenario]:
            print(f"{scenario}: {row['success_rate']:.0%} is below {TARGET[scenario]:.0%}: "
                  "not bundled", flush=True)  # fmt: skip
            continue
        dest = DEST / scenario
        dest.mkdir(parents=True, exist_ok=True)
        weights_only(best, dest)
        records[scenario] = rec
        record_path.write_text(json.dumps(records, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
