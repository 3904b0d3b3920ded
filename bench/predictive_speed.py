"""The predictive teacher's time per decision: its search model as first written (a full deep
copy of the env per search node, on the fast simulation), with copies that share the road
network (``telldrive.teachers.hindsight.copy_env``), and today's (those copies on the batched
simulator), episode for episode in one run, with the decisions checked equal.

    python bench/predictive_speed.py --seed 910000 --episodes 20 \
        --out bench/results/predictive-teacher-speed.md

Each episode of the intersection (seed SEED + k) is driven by each in turn, on the same env;
every decision's action and reasoning must be equal (the script stops otherwise), and each
decision's latency is the teacher's own (``Advice.latency_ms``: building the model and
searching it).
"""

from __future__ import annotations

import argparse
import copy
import statistics
import sys
import time
from pathlib import Path
from typing import Any

from _report import header, write  # bench/ (the script's own folder)

import telldrive.teachers.hindsight as hindsight
import telldrive.teachers.predictive as predictive
from telldrive.driving import action_index, make_env, scene_from_env
from telldrive.teachers.predictive import PredictiveTeacher


def episode(teacher: PredictiveTeacher, seed: int) -> tuple[list[tuple[str, str]], list[float]]:
    env = make_env("intersection", {})
    env.reset(seed=seed)
    decisions, latency = [], []
    done = False
    while not done:
        advice = teacher.advise_one(scene_from_env(env))
        decisions.append((advice.action, advice.reasoning))
        latency.append(advice.latency_ms)
        _, _, terminated, truncated, _ = env.step(action_index(env, advice.action))
        done = terminated or truncated
    env.close()
    return decisions, latency


def as_first_written(on: bool) -> None:
    """The search model as first written: full deep copies (the fast simulation is asked for
    through the teacher's env config)."""
    fn: Any = copy.deepcopy if on else COPY_ENV
    hindsight.copy_env = fn
    predictive.copy_env = fn  # type: ignore[attr-defined]


COPY_ENV = hindsight.copy_env


#: The search models compared: (name, full deep copies, the teacher's env config).
MODELS: tuple[tuple[str, bool, dict[str, Any]], ...] = (
    ("as first written: full deep copies, fast simulation", True, {"simulation": "fast"}),
    ("copies that share the road network, fast simulation", False, {"simulation": "fast"}),
    ("today: copies that share the road network, batched simulator", False, {}),
)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seed", type=int, default=910000)
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    if args.episodes < 1:
        ap.error("--episodes must be at least 1")
    teachers = [PredictiveTeacher(env_config=config) for _, _, config in MODELS]
    ms: list[list[float]] = [[] for _ in MODELS]
    t0 = time.perf_counter()
    for k in range(args.episodes):
        seen = None
        for i, (_, full, _) in enumerate(MODELS):
            as_first_written(full)
            decisions, latency = episode(teachers[i], args.seed + k)
            if seen is not None and decisions != seen:
                print(
                    f"seed {args.seed + k}: the decisions differ ({MODELS[i][0]})", file=sys.stderr
                )
                return 1
            seen = decisions
            ms[i] += latency
        as_first_written(False)
        print(f"seed {args.seed + k}: {len(seen or [])} decisions, equal", flush=True)
    wall = time.perf_counter() - t0
    if len({t.nodes_used for t in teachers}) != 1:
        print("the searches simulated different numbers of decisions", file=sys.stderr)
        return 1
    assert teachers[-1]._template("intersection").config["simulation"] == "batched"

    def row(name: str, lat: list[float]) -> str:
        q = statistics.quantiles(lat, n=10)
        return (
            f"| {name} | {statistics.mean(lat):.0f} | {statistics.median(lat):.0f} | "
            f"{q[-1]:.0f} | {max(lat):.0f} | {sum(lat) / 1000:.1f} | "
            f"{sum(ms[0]) / sum(lat):.2f}x |"
        )

    lines = [
        "# The predictive teacher's time per decision",
        "",
        *header(),
        "",
        f"Intersection, seeds {args.seed} + k, {args.episodes} episodes, {len(ms[0])} "
        f"decisions, {teachers[0].nodes_used} simulated decisions in each teacher's searches. "
        "Each episode is driven by each search model in turn, and their decisions (action and "
        "reasoning) are equal at every step. Latency: the teacher's own per decision (building "
        f"the model and searching it), ms. Wall time of the run: {wall:.0f} s. Speed-up: the "
        "first row's total over the row's, in the same run.",
        "",
        "| search model | mean | median | 90th percentile | max | total (s) | speed-up |",
        "|---|---:|---:|---:|---:|---:|---:|",
        *(row(name, lat) for (name, _, _), lat in zip(MODELS, ms, strict=True)),
    ]
    print(write(args.out, lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
