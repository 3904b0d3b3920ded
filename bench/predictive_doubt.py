"""The predictive teacher with a doubt about the other drivers' desired speeds, against none.

The predictive teacher (``telldrive.teachers.predictive``) takes every other driver's desired
speed to be its profile's mean; ``bench/predictive_unknowns.py`` finds that most of its crashes
come from what that leaves out. With ``RuleParams.predict_speed_spread`` = d > 0 a plan must also
get through the model with every other driver's desired speed d higher and d lower. This bench
drives the teacher at each ``--spreads`` value on the intersection (seeds ``--seeds``+k, one env
at a time, as ``predictive_unknowns`` drives) and pairs each with d = 0 episode for episode.

    python bench/predictive_doubt.py --seeds 800000 --episodes 120 --spreads 0,0.5,1,1.5 \\
        --log bench/results/predictive-doubt/800000-120.jsonl \\
        --out bench/results/predictive-doubt.md

Resumable: each episode is appended to ``--log`` and not driven again.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _report import header, paired_letters, write  # noqa: E402
from predictive_unknowns import episode  # noqa: E402

from telldrive.driving import make_env  # noqa: E402
from telldrive.teachers.params import DEFAULT_PARAMS  # noqa: E402
from telldrive.teachers.predictive import PredictiveTeacher  # noqa: E402


def drive(seed: int, spread: float) -> tuple[str, float]:
    """The outcome letter (S, C, T) and the wall time [s] of one episode."""
    teacher = PredictiveTeacher(params=DEFAULT_PARAMS.changed(predict_speed_spread=spread))
    env = make_env("intersection", {})
    env.reset(seed=seed)
    t0 = time.perf_counter()
    outcome = episode(env, teacher)[0]
    return outcome, time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=800000, help="first seed")
    ap.add_argument("--episodes", type=int, default=120)
    ap.add_argument("--spreads", default="0,1", help="m/s, comma-separated; 0 is the default")
    ap.add_argument("--log", type=Path, default=Path("runs/predictive-doubt.jsonl"))
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    try:
        spreads = sorted({float(d) for d in args.spreads.split(",")} | {0.0})
        for d in spreads:
            DEFAULT_PARAMS.changed(predict_speed_spread=d)
    except ValueError as exc:
        ap.error(f"--spreads: {exc}")
    if args.episodes < 1:
        ap.error("--episodes must be at least 1")
    args.log.parent.mkdir(parents=True, exist_ok=True)
    done: dict[tuple[int, float], dict[str, float | str]] = {}
    if args.log.exists():
        for line in args.log.read_text().splitlines():
            r = json.loads(line)
            done[(r["seed"], float(r["spread"]))] = r
    t0 = time.time()
    seeds = range(args.seeds, args.seeds + args.episodes)
    runs: dict[float, str] = {}
    secs: dict[float, float] = {}
    driven = 0
    for d in spreads:
        for s in seeds:
            if (s, d) not in done:
                o, wall = drive(s, d)
                done[(s, d)] = {"seed": s, "spread": d, "outcome": o, "s": round(wall, 2)}
                driven += 1
                with args.log.open("a") as f:
                    f.write(json.dumps(done[(s, d)]) + "\n")
        runs[d] = "".join(str(done[(s, d)]["outcome"]) for s in seeds)
        secs[d] = sum(float(done[(s, d)]["s"]) for s in seeds) / len(seeds)
    base = runs[0.0]
    lines = [
        "# The predictive teacher with a doubt about the other drivers' desired speeds",
        "",
        *header("  "),
        "",
        f"Intersection, default traffic, seeds {args.seeds}+k ({args.episodes} episodes). d: "
        "`predict_speed_spread` (a plan must also get through the model with every other "
        "driver's desired speed d higher and d lower). Success [95% Wilson interval], crashes / "
        "timeouts, the paired difference against d = 0 with its 95% interval, and the mean wall "
        "time of an episode (one process; others may have shared the machine):",
        "",
        "| d (m/s) | success | crash / timeout | against d = 0 | episodes that differ | s per "
        "episode |",
        "|---|---|---|---|---|---:|",
    ]
    for d, x in runs.items():
        cells = paired_letters(x, base, seeds)
        lines.append(f"| {d:g} | {' | '.join(cells)} | {secs[d]:.1f} |")
    logged = len(spreads) * len(seeds) - driven
    lines += [
        "",
        f"Wall time of this invocation: {time.time() - t0:.0f} s for {driven} episodes driven; "
        f"{logged} more read from `{args.log}`.",
    ]
    write(args.out, lines)


if __name__ == "__main__":
    main()
