"""Learning curves: la-ppo vs a-ppo vs v-ppo, several seeds, 95% confidence bands.

    python bench/learning.py --scenarios intersection,merge --steps 30000 --seeds 0,1,2 --jobs 2
    (make bench-learning: the default observation; make bench-learning-kinematics: without the
    ego-state rows)

Evaluation: 20 episodes after every rollout (the policy changes once per rollout).

Runs land in runs/learning/<scenario>/<algo>/seed<k> (finished runs are reused); the plots and
bench/results/learning.md are written from their eval records.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
from _report import header  # bench/ (the script's own folder)

ALGOS = ("la-ppo", "a-ppo", "v-ppo")


def run_dir(root: Path, scenario: str, algo: str, seed: int) -> Path:
    return root / scenario / algo / f"seed{seed}"


def finished(out: Path, steps: int) -> bool:
    meta = out / "checkpoints" / "last" / "meta.json"
    return meta.exists() and json.loads(meta.read_text())["state"]["global_step"] >= steps


def check_reuse(out: Path, env_config: dict[str, Any], sets: list[str]) -> None:
    """Refuse to reuse a run made with other env overrides (the ego_state default included) or
    other ``--set`` values."""
    from telldrive.driving.observation import EGO_STATE_DEFAULT
    from telldrive.rl.checkpoint import read_meta

    last = out / "checkpoints" / "last"
    if not (last / "meta.json").exists():
        return
    cfg = read_meta(last)["config"]
    had = {"ego_state": EGO_STATE_DEFAULT, **cfg["env_config"]}
    want = {"ego_state": EGO_STATE_DEFAULT, **env_config}
    if had != want:
        raise SystemExit(f"{out} was run with env overrides {had}, not {want}: use another --root")
    from telldrive.cli.train import train_settings  # what `telldrive train --set` reads

    for key, value in train_settings(sets).items():
        if cfg.get(key) != value:
            raise SystemExit(f"{out} was run with {key}={cfg.get(key)!r}: use another --root")


def train(root: Path, scenario: str, algo: str, seed: int, steps: int, args: Any) -> Path:
    out = run_dir(root, scenario, algo, seed)
    meta = out / "checkpoints" / "last" / "meta.json"
    check_reuse(out, json.loads(args.env_config), args.set)
    if finished(out, steps) or args.report_only:
        return out
    cmd = [sys.executable, "-m", "telldrive.cli", "train", "--no-progress"]
    if meta.exists():
        cmd += ["--resume", str(out)]
    else:
        cmd += [
            "--scenario",
            scenario,
            "--algo",
            algo,
            "--steps",
            str(steps),
            "--seed",
            str(seed),
            "--num-envs",
            str(args.num_envs),
            "--eval-every",
            str(args.eval_every),
            "--eval-episodes",
            str(args.eval_episodes),
            "--out",
            str(out),
        ]
        if args.env_config != "{}":
            env_file = out.parent / "env-config.json"
            env_file.parent.mkdir(parents=True, exist_ok=True)
            env_file.write_text(args.env_config)
            cmd += ["--env-config", str(env_file)]
        for kv in args.set:
            cmd += ["--set", kv]
    subprocess.run(cmd, check=True)
    return out


def curve(out: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    evals = [json.loads(x) for x in (out / "log.jsonl").read_text().splitlines()]
    evals = [e for e in evals if e["type"] == "eval"]
    return (
        np.array([e["step"] for e in evals]),
        np.array([e["success_rate"] for e in evals]),
        np.array([e["mean_return"] for e in evals]),
    )


def band(curves: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    n = min(len(c) for c in curves)
    m = np.stack([c[:n] for c in curves])
    mean = m.mean(0)
    half = 1.96 * m.std(0, ddof=1) / np.sqrt(len(curves)) if len(curves) > 1 else 0 * mean
    return mean, half


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenarios", default="intersection,merge")
    ap.add_argument("--steps", type=int, default=30_000)
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--num-envs", type=int, default=1)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--eval-every", type=int, default=1600, help="the policy changes per rollout")
    ap.add_argument("--eval-episodes", type=int, default=20)
    ap.add_argument("--report-only", action="store_true", help="report the finished runs only")
    ap.add_argument("--root", default="runs/learning")
    ap.add_argument("--out", default="bench/results")
    ap.add_argument("--algos", default=",".join(ALGOS))
    ap.add_argument("--env-config", default="{}", help="env overrides (JSON) for every run")
    ap.add_argument("--name", default="learning", help="results: <out>/<name>.md, <name>-*.png")
    ap.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a training setting for every new run (telldrive train --set), e.g. relax_until=1.0",
    )
    a = ap.parse_args()
    import typer

    from telldrive.cli.train import train_settings

    try:
        train_settings(a.set)  # a bad --set fails here, naming it, before any run
    except typer.Exit as exc:
        raise SystemExit(exc.exit_code) from None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    root = Path(a.root)
    seeds = [int(s) for s in a.seeds.split(",")]
    # Seed-major order: an interrupted benchmark has every algo for its first seeds.
    algos = a.algos.split(",")
    cells = [(s, al, k) for s in a.scenarios.split(",") for k in seeds for al in algos]
    with ThreadPoolExecutor(a.jobs) as pool:
        list(pool.map(lambda c: train(root, c[0], c[1], c[2], a.steps, a), cells))
    rows = []
    per_seed: list[str] = []
    for scenario in a.scenarios.split(","):
        done = [
            k
            for k in seeds
            if all(finished(run_dir(root, scenario, al, k), a.steps) for al in algos)
        ]
        if not done:
            continue
        fig, axes = plt.subplots(1, 2, figsize=(11, 4))
        for algo in algos:
            cs = [curve(run_dir(root, scenario, algo, k)) for k in done]
            steps = cs[0][0][: min(len(c[0]) for c in cs)]
            for ax, idx, label in ((axes[0], 1, "success rate"), (axes[1], 2, "eval return")):
                mean, half = band([c[idx] for c in cs])
                ax.plot(steps, mean, label=algo)
                ax.fill_between(steps, mean - half, mean + half, alpha=0.2)
                ax.set_xlabel("env steps")
                ax.set_ylabel(label)
            s_mean, _ = band([c[1] for c in cs])
            reach = steps[np.argmax(s_mean >= 0.7)] if np.any(s_mean >= 0.7) else None
            rows.append(
                (
                    scenario,
                    algo,
                    len(done),
                    float(s_mean[-1]),
                    float(band([c[2] for c in cs])[0][-1]),
                    reach,
                )
            )
        per_seed += [
            "",
            f"{scenario}, per seed (final success; first evaluation at or above 70%; peak):",
            "",
            "| algo | " + " | ".join(f"seed {k}" for k in done) + " |",
            "|---|" + "---|" * len(done),
        ]
        for algo in algos:
            cells_ = []
            for k in done:
                st, sr, _ = curve(run_dir(root, scenario, algo, k))
                first = int(st[np.argmax(sr >= 0.7)]) if np.any(sr >= 0.7) else "never"
                cells_.append(f"{sr[-1]:.0%}; {first}; {sr.max():.0%}")
            per_seed.append(f"| {algo} | " + " | ".join(cells_) + " |")
        axes[0].legend()
        fig.suptitle(f"{scenario}: mean and 95% CI over seeds {done}")
        fig.tight_layout()
        fig.savefig(Path(a.out) / f"{a.name}-{scenario}.png", dpi=100)
    table = [
        "| scenario | algo | seeds | final success | final return | steps to 70% success |",
        "|---|---|---|---|---|---|",
    ]
    table += [
        f"| {s} | {al} | {n} | {sr:.0%} | {r:.2f} |"
        f" {reach if reach is not None else 'not reached'} |"
        for s, al, n, sr, r, reach in rows
    ]
    text = (
        "# Learning: la-ppo vs a-ppo vs v-ppo\n\n" + "\n".join(header()) + "\n"
        f"Env overrides: `{a.env_config}`\n\n"
        + "\n".join(table)
        + "\n"
        + "\n".join(per_seed)
        + "\n"
    )
    (Path(a.out) / f"{a.name}.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
