"""Probes of the rule teacher's intersection rules (issue 18's 88%): variants of how it reads
other vehicles at a crossing, each driven on the same episodes as the default teacher and
paired with it.

    python bench/teacher_probes.py --episodes 200 --seed 910000 \
        --out bench/results/teacher-probes.md

Variants (each changes one thing in ``telldrive.teachers.rule``'s assessment of a plan, for
the intersection; the memory-less teacher with default parameters otherwise):

- ``default``: the teacher as it is;
- ``regulation-yield``: a moving crossing vehicle within 3 s of its conflict point is taken as
  yielding, and left out, when highway-env's ``RegulatedRoad`` would make it yield to the ego:
  its lane's priority below the ego's, or equal and farther from the conflict point;
- ``no-stopped-shortcut``: the rule "a stopped vehicle at its conflict point yields" applies
  only to vehicles whose lane has no priority over the ego's left turn (priority 0); the others
  are predicted to pull away (``_other_interval``'s model of a stopped vehicle).

Lane priorities are the intersection's map (highway-env's ``IntersectionEnv._make_road``): 3 for
the east-west road's straight lanes and right turns, 2 for its left turns, 1 for the
north-south road's straight lanes and right turns, 0 for its left turns (the ego's turn). The
Scene names every vehicle's lane, so a teacher can know them. Seeds 910000+k are apart from
every other set in use.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from _report import header, write  # bench/ (the script's own folder)

from telldrive.driving import action_index
from telldrive.evaluation import MAX_BATCH, run_episodes
from telldrive.schemas import Scene
from telldrive.teachers import rule
from telldrive.teachers.loop import Outcome, paired, wilson

VARIANTS = ("default", "regulation-yield", "no-stopped-shortcut")
#: highway-env's RegulatedRoad looks this far ahead for conflicts [s]
REGULATION_HORIZON_S = 3.0


def priority(lane: str) -> int:
    """The intersection lane's priority, from its 'from>to:id' name (-1: not a junction lane)."""
    a, b = lane.split(":")[0].split(">")
    horizontal = int(a[-1]) % 2 == 1
    base = 3 if horizontal else 1
    if a.startswith("o") and b.startswith("ir"):  # approach
        return base
    if a.startswith("ir") and b.startswith("il"):  # inside the junction
        left_turn = int(b[-1]) == (int(a[-1]) + 1) % 4
        return base - 1 if left_turn else base
    if a.startswith("il"):  # exit: the priority of the corner it belongs to
        return 3 if (int(a[-1]) + 1) % 2 == 1 else 1
    return -1


def _assess(variant: str) -> Callable[..., rule.Assessment]:
    """``rule._assess_plan`` with the variant's reading of crossing vehicles."""
    default = rule._assess_plan

    def assess(scene: Scene, plan: rule.Plan, p: rule.RuleParams = rule.DEFAULT_PARAMS) -> Any:
        if variant == "regulation-yield":
            ego = priority(scene.ego.lane)
            kept = []
            for v in scene.vehicles:
                c = v.conflict
                if c is not None and c.kind == "crossing" and v.speed > 0.5:
                    other = priority(v.lane)
                    yields = other < ego or (other == ego and c.other_distance > c.ego_distance)
                    if yields and c.other_distance / v.speed < REGULATION_HORIZON_S:
                        continue
                kept.append(v)
            return default(scene.model_copy(update={"vehicles": kept}), plan, p)
        # no-stopped-shortcut: the same loop as rule._assess_plan, the crossing rule per vehicle
        worst, worst_v = "no conflict", 0.0
        kind: str | None = None
        speed: float | None = None
        no_shortcut = p.model_copy(update={"yield_speed": -1.0})
        for veh in scene.vehicles:
            c = veh.conflict
            if c is None:
                continue
            if c.kind == "crossing":
                q = no_shortcut if priority(veh.lane) > 0 else p
                v = rule._crossing_violation(plan, c, veh.speed, veh.length, q)
            elif c.kind == "following":
                v = rule._following_violation(plan, c.ego_distance, veh.speed, p)
            else:
                v = rule._behind_violation(plan, c.other_distance, veh.speed)
            if v > worst_v:
                worst_v, worst = v, f"vehicle {veh.id} ({c.kind}, TTCP {rule._fmt(c.ttcp)})"
                kind, speed = c.kind, veh.speed
        return rule.Assessment(plan.action, worst_v, worst, float(plan.s[-1]), kind, speed)

    return assess


def drive(variant: str, episodes: int, seed: int) -> list[Outcome]:
    default = rule._assess_plan
    if variant != "default":
        rule._assess_plan = _assess(variant)
    try:
        teacher = rule.RuleTeacher()

        def choose(env: Any, scene: Scene, obs: Any) -> int:
            return action_index(env, teacher.advise_one(scene).action)

        got = run_episodes("intersection", choose, episodes, seed, {}, batch=MAX_BATCH)
        return [Outcome(seed + k, r.success, r.crashed, r.steps) for k, r in enumerate(got)]
    finally:
        rule._assess_plan = default


def rate(found: list[Outcome]) -> str:
    k, n = sum(o.success for o in found), len(found)
    low, high = wilson(k, n)
    crashes = sum(o.crashed for o in found)
    timeouts = n - k - crashes
    return f"{k / n:.1%} [{low:.1%}, {high:.1%}], {crashes} / {timeouts}"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--episodes", type=int, default=200)
    ap.add_argument("--seed", type=int, default=910_000)
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    base = drive("default", args.episodes, args.seed)
    lines = [
        "# Probes of the rule teacher's crossing rules on the intersection",
        "",
        *header(),
        "",
        f"{args.episodes} episodes (seeds {args.seed}+k), the memory-less rule teacher with "
        "default parameters; each variant changes one rule (the script's docstring). Success "
        "[95% Wilson interval], crashes / timeouts (episodes), and the paired difference "
        "against the default on the same episodes.",
        "",
        "| variant | success, crashes / timeouts | minus default |",
        "|---|---|---|",
        f"| default | {rate(base)} | |",
    ]
    for variant in VARIANTS[1:]:
        got = drive(variant, args.episodes, args.seed)
        d, (low, high) = paired(got, base)
        lines.append(f"| {variant} | {rate(got)} | {d:+.1%} [{low:+.1%}, {high:+.1%}] |")
    write(args.out, lines)
    return 0


if __name__ == "__main__":
    sys.exit(main())
