"""The predictive teacher's time per decision: its search model as first written (a full deep
copy of the env per search node, on the fast simulation) against today's (the batched
simulator, and copies that share the road network: ``telldrive.teachers.hindsight.copy_env``),
episode for episode in one run, with the decisions checked equal.

    python bench/predictive_speed.py --seed 910000 --episodes 20 \
        --out bench/results/predictive-teacher-speed.md

Each episode of the intersection (seed SEED + k) is driven twice, first by the teacher as
first written, then by today's, on the same env; every decision's action and reasoning must be
equal (the script stops otherwise), and each decision's latency is the teacher's own
(``Advice.latency_ms``: building the model and searching it).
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


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seed", type=int, default=910000)
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    if args.episodes < 1:
        ap.error("--episodes must be at least 1")
    old_t, new_t = PredictiveTeacher(env_config={"simulation": "fast"}), PredictiveTeacher()
    old_ms: list[float] = []
    new_ms: list[float] = []
    t0 = time.perf_counter()
    for k in range(args.episodes):
        as_first_written(True)
        old, lat_old = episode(old_t, args.seed + k)
        as_first_written(False)
        new, lat_new = episode(new_t, args.seed + k)
        if old != new:
            print(f"seed {args.seed + k}: the decisions differ", file=sys.stderr)
            return 1
        old_ms += lat_old
        new_ms += lat_new
        print(f"seed {args.seed + k}: {len(new)} decisions, equal", flush=True)
    wall = time.perf_counter() - t0
    if old_t.nodes_used != new_t.nodes_used:
        print("the searches simulated different numbers of decisions", file=sys.stderr)
        return 1

    def row(name: str, ms: list[float]) -> str:
        q = statistics.quantiles(ms, n=10)
        total = sum(ms) / 1000
        return (
            f"| {name} | {statistics.mean(ms):.0f} | {statistics.median(ms):.0f} | "
            f"{q[-1]:.0f} | {max(ms):.0f} | {total:.1f} |"
        )

    lines = [
        "# The predictive teacher's time per decision",
        "",
        *header(),
        "",
        f"Intersection, seeds {args.seed} + k, {args.episodes} episodes, {len(new_ms)} "
        f"decisions, {new_t.nodes_used} simulated decisions in each teacher's searches. Each "
        "episode is driven by both teachers in turn, and their decisions (action and reasoning) "
        "are equal at every step. Latency: the teacher's own per decision (building the model "
        f"and searching it), ms. Wall time of the run: {wall:.0f} s.",
        "",
        "| search model | mean | median | 90th percentile | max | total (s) |",
        "|---|---:|---:|---:|---:|---:|",
        row("as first written: full deep copies, fast simulation", old_ms),
        row("today: copies share the road network, batched simulator", new_ms),
        "",
        f"Ratio of the totals: {sum(old_ms) / sum(new_ms):.2f}x faster today.",
    ]
    print(write(args.out, lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
