"""Where a training run's time goes, per process: a py-spy profile sorted into phases.

    python bench/train_profile.py --record --steps 100000 --out bench/results/train-profile.md
    python bench/train_profile.py --raw /tmp/prof/train.txt --out ...   # an existing profile

``--record`` runs ``telldrive train --scenario intersection --algo la-ppo --steps N`` (the
defaults otherwise) under ``py-spy record --subprocesses -f raw`` and sorts each sample of each
process into the first phase of PHASES whose frame it holds. py-spy samples the Python
stacks of the main process and of the env worker; the times are samples / rate, so they count
busy time (py-spy slows the run itself down, so the wall time is longer than without it).
"""

from __future__ import annotations

import argparse
import collections
import datetime as dt
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

#: (phase, frames that put a sample in it), the first match wins: a reset inside an
#: evaluation is the evaluation's, a reset inside a rollout step is "reset".
PHASES: list[tuple[str, tuple[str, ...]]] = [
    ("PPO update", ("_update (telldrive/rl/trainer",)),
    ("evaluations", ("evaluate_policy",)),
    ("reflection (in-process)", ("_reflect_locally", "_try_lesson")),
    ("env reset (the intersection's 3 s warm-up)", ("SceneInfo.reset",)),
    ("env simulation (batched)", ("presimulate",)),
    ("env observe, reward, info", ("SceneInfo.step",)),
    ("teacher advice", ("advise",)),
    ("policy forward", ("networks.py",)),
    ("waiting for the other process", ("recv", "poll", "wait (")),
]


def _process(stack: str) -> str:
    frames = stack.split(";")
    procs = [f for f in frames if f.startswith("process ")]
    return procs[-1].split(":")[0] if procs else "?"


def aggregate(raw: Path) -> tuple[dict[str, collections.Counter[str]], dict[str, int]]:
    phases: dict[str, collections.Counter[str]] = collections.defaultdict(collections.Counter)
    totals: collections.Counter[str] = collections.Counter()
    for line in raw.read_text().splitlines():
        if not line.strip():
            continue
        stack, n_text = line.rsplit(" ", 1)
        n = int(n_text)
        proc = _process(stack)
        totals[proc] += n
        for name, keys in PHASES:
            if any(k in stack for k in keys):
                phases[proc][name] += n
                break
        else:
            phases[proc]["other"] += n
    return phases, dict(totals)


def report(raw: Path, rate: int, command: str, wall_s: float | None) -> str:
    phases, totals = aggregate(raw)
    # the main process is the one that runs the update; the busiest other one is the worker
    main = max(totals, key=lambda p: phases[p]["PPO update"])
    others = sorted((p for p in totals if p != main), key=lambda p: -totals[p])
    procs = [(main, "main process")] + [(p, "env worker") for p in others[:1]]
    names = [n for n, _ in PHASES] + ["other"]
    lines = [
        "# Where a training run's time goes (py-spy, per process)",
        "",
        f"Command: `{command}`  ",
        f"Date: {dt.datetime.now(dt.UTC):%Y-%m-%d %H:%M} UTC  ",
        f"Machine: {platform.machine()}, Python {platform.python_version()}  ",
        f"Sampling: {rate} Hz, busy time = samples / rate"
        + (f"; wall time under py-spy {wall_s:.0f} s" if wall_s else ""),
        "",
        "| phase | " + " | ".join(label for _, label in procs) + " |",
        "|---|" + "---:|" * len(procs),
    ]
    for name in names:
        cells = []
        for p, _ in procs:
            n = phases[p][name]
            cells.append(f"{n / rate:.0f} s ({n / max(totals[p], 1):.0%})")
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    lines.append(
        "| **busy in all** | "
        + " | ".join(f"**{totals[p] / rate:.0f} s**" for p, _ in procs)
        + " |"
    )
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--raw", type=Path, help="an existing py-spy raw profile")
    ap.add_argument("--record", action="store_true", help="record a new one")
    ap.add_argument("--steps", type=int, default=100_000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--rate", type=int, default=40)
    ap.add_argument("--out", type=Path)
    args = ap.parse_args()
    train = (
        f"telldrive train --scenario intersection --algo la-ppo --steps {args.steps} "
        f"--seed {args.seed} --no-progress"
    )
    wall = None
    if args.record:
        spy = shutil.which("py-spy") or str(Path(sys.executable).with_name("py-spy"))
        tmp = Path(tempfile.mkdtemp(prefix="train-profile-"))
        raw = tmp / "profile.txt"
        cmd = [spy, "record", "-r", str(args.rate), "--subprocesses", "-f", "raw", "-o", str(raw)]
        cmd += ["--", sys.executable, "-m", "telldrive.cli", *train.split()[1:]]
        cmd += ["--out", str(tmp / "run")]
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True)
        wall = time.perf_counter() - t0
    elif args.raw:
        raw = args.raw
    else:
        ap.error("give --raw FILE or --record")
    command = f"py-spy record -r {args.rate} --subprocesses -f raw -- {train}"
    text = report(raw, args.rate, command, wall)
    if args.out:
        args.out.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
