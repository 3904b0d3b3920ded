"""Does the predictive teacher gain from reading each free driver's desired speed off its speed?

The predictive teacher (``telldrive.teachers.predictive``) takes every other driver's desired
speed to be its profile's mean, which is what the Scene leaves out
(``bench/predictive_unknowns.py`` replays its failures with the true values). A driver with no
leader close ahead drives near its own desired speed (IDM reaches it within about a second),
so its speed is an estimate from the Scene alone. This bench drives the teacher on the
intersection with, for each other vehicle faster than 1 m/s and with no leader within
``--free-m`` on its lane, the desired speed ``w * speed + (1 - w) * profile mean``, and the
default teacher (``w = 0``) on the same seeds, and pairs them episode for episode.

    python bench/predictive_observed.py --seeds 930000 --episodes 100 --weights 0,1 \\
        --out bench/results/predictive-observed.md

Resumable: each episode is appended to ``--log`` and not driven again.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _report import header, paired_letters, write  # noqa: E402
from predictive_unknowns import episode  # noqa: E402

from telldrive.driving import make_env  # noqa: E402
from telldrive.schemas import Scene  # noqa: E402
from telldrive.teachers.predictive import PredictiveTeacher  # noqa: E402


class Observed(PredictiveTeacher):
    """The predictive teacher whose free drivers' desired speeds lean on their speeds."""

    def __init__(self, weight: float, free_m: float) -> None:
        super().__init__()
        self.weight, self.free_m = weight, free_m

    def model(self, scene: Scene) -> Any:
        base = super().model(scene)
        if self.weight == 0:
            return base
        road, ego = base.road, base.controlled_vehicles[0]
        for v in road.vehicles:
            if v is ego or getattr(v, "abnormal", False) or v.speed <= 1.0:
                continue
            front, _ = road.neighbour_vehicles(v, v.lane_index)
            if front is not None and v.lane_distance_to(front) <= self.free_m:
                continue
            w = self.weight
            v.target_speed = max(w * float(v.speed) + (1 - w) * float(v.target_speed), 1.0)
        return base


def drive(seed: int, weight: float, free_m: float) -> str:
    env = make_env("intersection", {})
    env.reset(seed=seed)
    return episode(env, Observed(weight, free_m))[0]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=930000, help="first seed")
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--weights", default="0,1", help="comma-separated; 0 is the default teacher")
    ap.add_argument("--free-m", type=float, default=40.0)
    ap.add_argument("--log", type=Path, default=Path("runs/predictive-observed.jsonl"))
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    weights = sorted({float(w) for w in args.weights.split(",")} | {0.0})
    args.log.parent.mkdir(parents=True, exist_ok=True)
    done: dict[tuple[int, float, float], str] = {}
    if args.log.exists():
        for line in args.log.read_text().splitlines():
            r = json.loads(line)
            done[(r["seed"], float(r["w"]), float(r["free"]))] = r["o"]
    t0 = time.time()
    seeds = range(args.seeds, args.seeds + args.episodes)
    runs: dict[float, str] = {}
    driven = 0
    for w in weights:
        letters = []
        for s in seeds:
            key = (s, w, args.free_m)
            if key not in done:
                done[key] = drive(s, w, args.free_m)
                driven += 1
                with args.log.open("a") as f:
                    f.write(json.dumps({"seed": s, "w": w, "free": args.free_m, "o": done[key]}))
                    f.write("\n")
            letters.append(done[key])
        runs[w] = "".join(letters)
    base = runs[0.0]
    lines = [
        "# The predictive teacher with desired speeds read off the free drivers' speeds",
        "",
        *header("  "),
        "",
        f"Intersection, default traffic, seeds {args.seeds}+k ({args.episodes} episodes; a "
        f"vehicle is free with no leader within {args.free_m:g} m). Success [95% Wilson "
        "interval], crashes / timeouts, and the paired difference against the default teacher "
        "(w = 0) with its 95% interval:",
        "",
        "| w | success | crash / timeout | against w = 0 | episodes that differ |",
        "|---|---|---|---|---|",
    ]
    for w, x in runs.items():
        lines.append(f"| {w:g} | {' | '.join(paired_letters(x, base, seeds))} |")
    logged = len(weights) * len(seeds) - driven
    lines += [
        "",
        f"Wall time of this invocation: {time.time() - t0:.0f} s for {driven} episodes driven; "
        f"{logged} more read from `{args.log}`, driven earlier by the same code.",
    ]
    write(args.out, lines)


if __name__ == "__main__":
    main()
