"""What the predictive teacher does not know, and what it costs: its failures replayed with
the true values of what a Scene leaves out.

The predictive teacher (``telldrive.teachers.predictive``) rebuilds the road from the Scene and
assumes what the Scene does not carry: each other driver's desired speed (its profile's mean),
its IDM exponent, and whether it is yielding right now (highway-env's ``RegulatedRoad`` sets a
yielding vehicle's desired speed to 0, and to the lane's speed limit once it pulls away). This
bench drives the teacher on a set of seeds, then drives each failed episode again with the
model's assumptions replaced by the env's true values, one kind at a time:

- ``speeds``: every other vehicle's true desired speed (yields included);
- ``yield``: only the yield state (a yielding vehicle and one that pulled away after yielding);
- ``noise``: only the desired speeds that yields left alone (the profile's random spread);
- ``exact``: every driver parameter (desired speed, IDM exponent, headways, accelerations).

Each other vehicle of the model is matched to the nearest true vehicle. An episode that an
oracle turns into an arrival failed for lack of that knowledge (or for the margin around it).

    python bench/predictive_unknowns.py --seeds 999 --episodes 100 \
        --out bench/results/predictive-unknowns.md
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _report import header  # noqa: E402

from telldrive.driving import action_index, make_env, scene_from_env  # noqa: E402
from telldrive.teachers.loop import wilson  # noqa: E402
from telldrive.teachers.predictive import PredictiveTeacher  # noqa: E402

DRIVER = ["target_speed", "DELTA", "TIME_WANTED", "DISTANCE_WANTED", "COMFORT_ACC_MAX"]
DRIVER += ["COMFORT_ACC_MIN", "POLITENESS"]
ORACLES = ("speeds", "yield", "noise", "exact")


def _yielded(u: Any) -> bool:
    """Yielding now, or pulled away after a yield (desired speed: the lane's limit)."""
    limit = getattr(getattr(u, "lane", None), "speed_limit", None)
    return bool(getattr(u, "is_yielding", False)) or (
        limit is not None and abs(float(u.target_speed) - float(limit)) < 1e-9
    )


def _inform(model: Any, env: Any, oracle: str) -> None:
    """Replace the model's assumptions about the other drivers with the env's true values."""
    ego = env.unwrapped.vehicle
    true = [v for v in env.unwrapped.road.vehicles if v is not ego]
    if not true:
        return
    for v in model.road.vehicles:
        if v is model.controlled_vehicles[0]:
            continue
        u = true[int(np.argmin([np.linalg.norm(t.position - v.position) for t in true]))]
        if oracle == "exact":
            for a in DRIVER:
                if hasattr(u, a):
                    setattr(v, a, getattr(u, a))
        elif oracle == "speeds" or (oracle == "yield") == _yielded(u):
            v.target_speed = u.target_speed
        if oracle in ("exact", "speeds", "yield") and getattr(u, "is_yielding", False):
            v.is_yielding, v.yield_timer, v.color = True, u.yield_timer, u.color


def drive(seed: int, oracle: str | None) -> dict[str, Any]:
    env = make_env("intersection", {})
    env.reset(seed=seed)
    teacher = PredictiveTeacher()
    if oracle is not None:
        build = teacher.model

        def model(scene: Any) -> Any:
            m = build(scene)
            _inform(m, env, oracle)
            return m

        teacher.model = model  # type: ignore[method-assign]
    outcome, ms = episode(env, teacher)
    return {"seed": seed, "oracle": oracle, "outcome": outcome, "ms": ms}


def episode(env: Any, teacher: Any) -> tuple[str, float]:
    """Drive the reset ``env`` to its end with ``teacher`` (then close it): the outcome (S
    arrived, C crashed, T timed out) and the mean advice latency [ms]."""
    latencies = []
    try:
        while True:
            advice = teacher.advise_one(scene_from_env(env))
            latencies.append(advice.latency_ms)
            _, _, terminated, truncated, info = env.step(action_index(env, advice.action))
            if terminated or truncated:
                outcome = "S" if info.get("success") else "C" if info.get("crashed") else "T"
                return outcome, float(np.mean(latencies))
    finally:
        env.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=999, help="first seed")
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--log", type=Path, default=Path("runs/predictive-unknowns.jsonl"))
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    args.log.parent.mkdir(parents=True, exist_ok=True)
    done: dict[tuple[int, str | None], dict[str, Any]] = {}
    if args.log.exists():  # resumable
        for line in args.log.read_text().splitlines():
            r = json.loads(line)
            done[(r["seed"], r["oracle"])] = r
    t0 = time.time()
    seeds = range(args.seeds, args.seeds + args.episodes)

    def get(seed: int, oracle: str | None) -> dict[str, Any]:
        if (seed, oracle) not in done:
            done[(seed, oracle)] = drive(seed, oracle)
            with args.log.open("a") as f:
                f.write(json.dumps(done[(seed, oracle)]) + "\n")
        return done[(seed, oracle)]

    base = [get(s, None) for s in seeds]
    failed = [r["seed"] for r in base if r["outcome"] != "S"]
    fixed = {o: [get(s, o) for s in failed] for o in ORACLES}
    n, wins = len(base), sum(r["outcome"] == "S" for r in base)
    lo, hi = wilson(wins, n)
    lines = [
        "# The predictive teacher's failures with what the Scene leaves out: intersection",
        "",
        *header("  "),
        "",
        f"The teacher (default parameters: margin 1 m) on seeds {args.seeds}+k: "
        f"**{wins} of {n} arrive, {100 * wins / n:.1f}% [{100 * lo:.1f}, {100 * hi:.1f}]**, "
        f"{sum(r['outcome'] == 'C' for r in base)} crashes, "
        f"{sum(r['outcome'] == 'T' for r in base)} timeouts. Its {len(failed)} failed episodes "
        "driven again, the model told the true values (S arrived, C crashed, T timed out):",
        "",
        "| seed | teacher | " + " | ".join(ORACLES) + " |",
        "|---|---|" + "---|" * len(ORACLES),
    ]
    by_seed = {r["seed"]: r for r in base}
    for k, s in enumerate(failed):
        row = [str(s), by_seed[s]["outcome"], *(fixed[o][k]["outcome"] for o in ORACLES)]
        lines.append("| " + " | ".join(row) + " |")
    lines.append(
        f"| arrived | 0 of {len(failed)} | "
        + " | ".join(f"{sum(r['outcome'] == 'S' for r in fixed[o])}" for o in ORACLES)
        + " |"
    )
    lines += ["", f"Wall time of this invocation: {time.time() - t0:.0f} s (cached episodes: 0 s)."]
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out:
        args.out.write_text(text)


if __name__ == "__main__":
    main()
