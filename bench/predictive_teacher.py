"""The model-predictive teacher against the rule teacher on the intersection, episode for
episode: success, crashes and timeouts, the paired difference, and the time per decision.

    python bench/predictive_teacher.py --sets 910000:200,999:100 --margins 0,1 \
        --heldout 910000:100 --out bench/results/predictive-teacher.md

Each set SEED:N drives episodes seed SEED + k, k < N, with the rule teacher (memory-less,
default parameters) and the predictive teacher at each ``--margins`` value (its ``margin_m``),
greedy, one env at a time for the predictive teacher (its searches dominate) and batched for
the rule teacher. Per-episode outcomes are kept in ``--cache`` (one JSON file per teacher,
margin and set), so an interrupted invocation goes on from where it stopped.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path
from typing import Any

from _report import header, write  # bench/ (the script's own folder)

from telldrive.driving import action_index
from telldrive.evaluation import MAX_BATCH, run_episodes
from telldrive.experiments.config import HELDOUT_TRAFFIC
from telldrive.schemas import Scene
from telldrive.teachers.loop import Outcome, paired, wilson
from telldrive.teachers.predictive import (
    HORIZON,
    MARGIN_M,
    MAX_SLACK,
    NODES,
    PredictiveTeacher,
)
from telldrive.teachers.rule import RuleTeacher


def drive(
    name: str, seed: int, episodes: int, cache: Path, margin: float = 0.0, heldout: bool = False
) -> tuple[list[Outcome], list[float], float]:
    """Outcomes, per-decision latencies [ms] and wall time [s] of teacher ``name`` on seeds
    seed + k (the predictive teacher with ``margin_m=margin``), on the default traffic or the
    paper grid's held-out traffic."""
    label = f"predictive-m{margin:g}" if name == "predictive" else name
    traffic = "-heldout" if heldout else ""
    path = cache / f"{label}{traffic}-{seed}-{episodes}.json"
    if path.exists():
        got = json.loads(path.read_text())
        return [Outcome(**o) for o in got["outcomes"]], got["latency_ms"], got["wall_s"]
    t0 = time.perf_counter()
    config = HELDOUT_TRAFFIC["intersection"] if heldout else {}
    teacher: Any = (
        PredictiveTeacher(margin_m=margin, env_config=config)
        if name == "predictive"
        else RuleTeacher()
    )
    latency: list[float] = []

    def choose(env: Any, scene: Scene, obs: Any) -> int:
        advice = teacher.advise_one(scene)
        latency.append(advice.latency_ms)
        return action_index(env, advice.action)

    batch = None if name == "predictive" else MAX_BATCH
    found = [
        Outcome(seed + k, r.success, r.crashed, r.steps)
        for k, r in enumerate(
            run_episodes("intersection", choose, episodes, seed, config, batch=batch)
        )
    ]
    wall = time.perf_counter() - t0
    cache.mkdir(parents=True, exist_ok=True)
    got = {"outcomes": [o.__dict__ for o in found], "latency_ms": latency, "wall_s": wall}
    path.write_text(json.dumps(got))
    return found, latency, wall


def rate(found: list[Outcome]) -> str:
    k, n = sum(o.success for o in found), len(found)
    low, high = wilson(k, n)
    crashes = sum(o.crashed for o in found)
    return f"{k / n:.1%} [{low:.1%}, {high:.1%}] of {n}, {crashes} / {n - k - crashes}"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sets", default="910000:200,999:100", help="SEED:EPISODES,...")
    ap.add_argument(
        "--margins", default=f"0,{MARGIN_M:g}", help="margin_m values [m], comma-separated"
    )
    ap.add_argument(
        "--heldout",
        default="",
        help="SEED:EPISODES,...: sets driven on the paper grid's held-out intersection traffic "
        "(telldrive.experiments.config.HELDOUT_TRAFFIC) too",
    )
    ap.add_argument("--cache", type=Path, default=Path("runs/predictive-teacher"))
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()

    def seed_sets(text: str, flag: str) -> list[tuple[int, int]]:
        try:
            got = [(int(a), int(b)) for a, b in (x.split(":") for x in text.split(",") if x)]
        except ValueError:
            ap.error(f"{flag}: expected SEED:EPISODES,..., got {text!r}")
        if any(n < 1 for _, n in got):
            ap.error(f"{flag}: every set needs at least 1 episode")
        return got

    sets = [(seed, n, False) for seed, n in seed_sets(args.sets, "--sets")]
    sets += [(seed, n, True) for seed, n in seed_sets(args.heldout, "--heldout")]
    try:
        margins = [float(m) for m in args.margins.split(",")]
    except ValueError:
        ap.error(f"--margins: expected numbers, comma-separated, got {args.margins!r}")
    lines = [
        "# The model-predictive teacher against the rule teacher: intersection",
        "",
        *header(),
        "",
        f"The predictive teacher (`telldrive.teachers.predictive`): the Scene's vehicles "
        f"rebuilt on the scenario's road and simulated forward; each decision searches the "
        f"next {HORIZON} decisions (at most {NODES} simulated, {MAX_SLACK} other than "
        "speed_up); margin: how much longer and wider the ego vehicle is taken in the model "
        f"(`margin_m`, default {MARGIN_M:g} m). The rule teacher: `telldrive.teachers.rule`, "
        "memory-less, default parameters. Success [95% Wilson interval] of N episodes, "
        "crashes / timeouts (episodes); minus the rule teacher, paired on the same episodes, "
        "95% interval; time per decision: the teacher's own call (`Advice.latency_ms`), mean "
        "and 95th percentile over all decisions; wall: the teacher's episodes, one env at a "
        "time, on a machine shared with other jobs.",
        "",
        "| seeds | teacher | success, crashes / timeouts | minus the rule teacher | "
        "ms per decision | wall s |",
        "|---|---|---|---|---|---|",
    ]

    def ms(x: list[float]) -> str:
        return f"{statistics.fmean(x):.1f} (p95 {sorted(x)[int(0.95 * (len(x) - 1))]:.1f})"

    for seed, n, heldout in sets:
        where = f"{seed}+k" + (", held-out traffic" if heldout else "")
        rule, rule_ms, rule_wall = drive("rule", seed, n, args.cache, heldout=heldout)
        lines.append(f"| {where} | rule | {rate(rule)} | | {ms(rule_ms)} | {rule_wall:.0f} |")
        for margin in margins:
            pred, pred_ms, wall = drive("predictive", seed, n, args.cache, margin, heldout)
            d, (low, high) = paired(pred, rule)
            lines.append(
                f"| {where} | predictive, margin {margin:g} m | {rate(pred)} | "
                f"{d:+.1%} [{low:+.1%}, {high:+.1%}] | {ms(pred_ms)} | {wall:.0f} |"
            )
    write(args.out, lines)
    return 0


if __name__ == "__main__":
    sys.exit(main())
