"""la-ppo with the teacher's closed loop against the open loop (issue 18, deliverable 5).

    python bench/loop_training.py --scenarios intersection,merge --steps 30000 --seeds 0,1,2
    (make bench-loop-training)

Closed loop: today's default, ``reflect_local`` (in training, flagged evaluation episodes are
reflected on in-process: new scenes into memory, corrected pairs into D_T, teacher lessons
validated and rolled back, the KL bound tightened on student lessons). Open loop: the same run
with ``--set reflect_local=false``. Both come from ``bench/learning.py`` (finished runs are
reused: ``--closed-root``, ``--open-root``), 16 envs (the trainer's default), a 20-episode
evaluation after every rollout.

Reported per scenario: the evaluation curves' 3-seed mean with its 95% band, final success
and steps to 70% (the first evaluation whose seed mean is at least 70%), and the last
checkpoints tested on 100 greedy episodes per seed and test set (``bench/checkpoints.py``, its
per-episode results cached in the run directories), paired seed for seed, pooled.
``--pair LABEL=A1,A2,..:B1,B2,..`` adds a paired test of other runs' last checkpoints (say
the paper's 1e5-step runs).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
from _report import header  # bench/ (the script's own folder)
from checkpoints import outcomes, rate
from learning import band, curve, finished, run_dir

from telldrive.teachers.loop import paired, wilson

SETTINGS = {"closed": [], "open": ["--set", "reflect_local=false"]}


def run_all(args: argparse.Namespace) -> None:
    for name, extra in SETTINGS.items():
        root = args.closed_root if name == "closed" else args.open_root
        cmd = [sys.executable, str(Path(__file__).with_name("learning.py"))]
        cmd += ["--scenarios", args.scenarios, "--steps", str(args.steps), "--seeds", args.seeds]
        cmd += ["--num-envs", str(args.num_envs), "--jobs", "1", "--algos", "la-ppo"]
        cmd += ["--root", root, "--out", args.scratch, "--name", f"loop-{name}", *extra]
        subprocess.run(cmd, check=True)


def _records(run: Path, kind: str) -> list[dict[str, Any]]:
    records = [json.loads(x) for x in (run / "log.jsonl").read_text().splitlines()]
    return [r for r in records if r["type"] == kind]


def last_sps(run: Path) -> float:
    """Steps/s of the whole run, from its last train record."""
    return float(_records(run, "train")[-1]["sps"])


def test_pair(a: list[Path], b: list[Path], seeds: list[int], n: int) -> list[str]:
    rows = []
    for first in seeds:
        pa = [outcomes(r, "last", first, n) for r in a]
        pb = [outcomes(r, "last", first, n) for r in b]
        diff, (lo, hi) = paired([o for x in pa for o in x], [o for x in pb for o in x])
        verdict = "closed above" if lo > 0 else "closed below" if hi < 0 else "n.s."
        per_seed = "; ".join(
            f"{(sum(o.success for o in x) - sum(o.success for o in y)) / n:+.0%}"
            for x, y in zip(pa, pb, strict=True)
        )
        rows.append(
            f"| {first}+k | {rate([o for x in pa for o in x])} | "
            f"{rate([o for x in pb for o in x])} | {100 * diff:+.1f} [{100 * lo:+.1f}, "
            f"{100 * hi:+.1f}] ({verdict}) | {per_seed} |"
        )
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", default="intersection,merge")
    ap.add_argument("--steps", type=int, default=30_000)
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--num-envs", type=int, default=16)
    ap.add_argument("--closed-root", default="runs/loop-closed")
    ap.add_argument("--open-root", default="runs/loop-open")
    ap.add_argument("--scratch", default="runs/loop-training", help="learning.py's own reports")
    ap.add_argument("--test-seeds", default="999,50000")
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--pair", action="append", default=[], metavar="LABEL=A1,..:B1,..")
    ap.add_argument("--report-only", action="store_true", help="test and report finished runs")
    ap.add_argument("--out", default="bench/results/loop-training.md")
    args = ap.parse_args()
    if not args.report_only:
        run_all(args)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    seeds = [int(s) for s in args.seeds.split(",")]
    tests = [int(s) for s in args.test_seeds.split(",")]
    scenarios = args.scenarios.split(",")
    roots = {"closed": Path(args.closed_root), "open": Path(args.open_root)}
    lines = [
        "# la-ppo with the teacher's closed loop vs the open loop",
        "",
        *header(),
        "",
        "Closed loop: the default (`reflect_local`: flagged evaluation episodes reflected on "
        "in-process, new scenes and corrections into memory and D_T, teacher lessons validated "
        "and rolled back, the KL bound tightened on student lessons). Open loop: "
        "`--set reflect_local=false`. la-ppo, 16 envs, the rule teacher for the first 10% of "
        f"the steps, {args.steps} steps, seeds {args.seeds}; a 20-episode evaluation after every "
        f"rollout; the last checkpoints tested on {args.episodes} greedy episodes per seed and "
        "test set, paired seed for seed (closed - open), pooled over the seeds. Success [95% "
        "Wilson interval], crash / timeout rates. Steps/s: a closed and an open run of each seed "
        "trained side by side (4 processes on 2 cores), so only their ratio compares.",
        "",
        "| scenario | loop | final evaluation (pooled over the seeds) "
        "| first step at 70% (seed mean) | training steps/s (seed mean) |",
        "|---|---|---|---|---|",
    ]
    fig, axes = plt.subplots(1, len(scenarios), figsize=(5.5 * len(scenarios), 4), squeeze=False)
    tables: list[str] = []
    for ax, scenario in zip(axes[0], scenarios, strict=True):
        dirs = {k: [run_dir(r, scenario, "la-ppo", s) for s in seeds] for k, r in roots.items()}
        if not all(finished(d, args.steps) for ds in dirs.values() for d in ds):
            lines.append(f"| {scenario} | - | unfinished | - | - |")
            continue
        for name, ds in dirs.items():
            cs = [curve(d) for d in ds]
            n = min(len(c[0]) for c in cs)
            steps = cs[0][0][:n]
            mean, half = band([c[1][:n] for c in cs])
            ax.plot(steps, mean, label=f"{name} loop")
            ax.fill_between(steps, mean - half, mean + half, alpha=0.2)
            reach = steps[np.argmax(mean >= 0.7)] if np.any(mean >= 0.7) else None
            shown = "never" if reach is None else str(reach)
            sps = np.mean([last_sps(d) for d in ds])
            final = [e for d in ds for e in _records(d, "eval")[-1:]]
            k = round(sum(e["success_rate"] * e["episodes"] for e in final))
            n_final = sum(e["episodes"] for e in final)
            lo, hi = wilson(k, n_final)
            lines.append(
                f"| {scenario} | {name} | {k / n_final:.0%} of {n_final} [{lo:.0%}, {hi:.0%}] "
                f"| {shown} | {sps:.0f} |"
            )
        ax.set_title(f"{scenario}: la-ppo, 3-seed mean, 95% band")
        ax.set_xlabel("env steps")
        ax.set_ylabel("evaluation success (20 episodes)")
        ax.legend()
        tables += [
            "",
            f"### {scenario}, {args.steps} steps: last checkpoints on test episodes",
            "",
            "| test seeds | closed loop | open loop | closed - open, paired (points) | per seed |",
            "|---|---|---|---|---|",
            *test_pair(dirs["closed"], dirs["open"], tests, args.episodes),
        ]
    plot = Path(args.out).with_suffix(".png")
    fig.tight_layout()
    fig.savefig(plot, dpi=90)
    lines += tables
    for spec in args.pair:
        label, _, rest = spec.partition("=")
        a, _, b = rest.partition(":")
        lines += [
            "",
            f"### {label}: last checkpoints on test episodes",
            "",
            f"Closed: {a}; open: {b}.",
            "",
            "| test seeds | closed loop | open loop | closed - open, paired (points) | per seed |",
            "|---|---|---|---|---|",
            *test_pair(
                [Path(x) for x in a.split(",")],
                [Path(x) for x in b.split(",")],
                tests,
                args.episodes,
            ),
        ]
    lines += ["", f"Curves: `{plot.name}`."]
    Path(args.out).write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
