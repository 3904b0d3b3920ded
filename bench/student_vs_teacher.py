"""Where a student fails and its teacher does not: the same test episodes driven by the
memory-less teacher (``--teacher``: rule, or predictive) and by each checkpoint, outcome against
outcome; in the student's timeouts that the teacher drives home, what the teacher would do in
the states where the student stands waiting, and in those where it approaches the junction; in
the student's crashes that the teacher avoids, what the teacher would do in the student's last
decisions before the crash.

    python bench/student_vs_teacher.py --runs R0,R1,R2 [--checkpoint last] [--scenario
        intersection] [--episodes 100] [--seed 10000] [--teacher rule] \
        --out bench/results/student-vs-teacher.md

Each RUN is a training run's folder (``RUN/checkpoints/NAME``; an experiment cell's ``run``).
Greedy policies, batched episodes (seed + k). A state counts as waiting when the ego vehicle
is slower than 2 m/s and has not entered the junction (``distance_to_junction`` >= 0, or no
junction); the teacher's advice there is asked of the same Scene the student saw.
"""

from __future__ import annotations

import argparse
import sys
from collections import Counter
from pathlib import Path
from typing import Any

from _report import header, run_name, write  # bench/ (the script's own folder)

from telldrive.driving import action_index
from telldrive.evaluation import MAX_BATCH, EpisodeTrace, policy_chooser, run_episodes
from telldrive.rl import load_checkpoint
from telldrive.schemas import Scene
from telldrive.teachers.rule import RuleTeacher

WAITING_SPEED = 2.0  # [m/s]
CRASH_WINDOW = 5  # the student's last decisions before a crash that are compared


def _letters(results: Any) -> str:
    return "".join("s" if r.success else "c" if r.crashed else "t" for r in results)


def _actions_table(pairs: Counter[tuple[str, str]], title: str) -> list[str]:
    """(student action, teacher advice) counts as a Markdown table under ``title`` ({n}: states)."""
    n = sum(pairs.values())
    rows = [f"| {a} | {b} | {k} | {k / n:.0%} |" for (a, b), k in pairs.most_common()]
    return [
        "",
        title.format(n=n),
        "",
        "| student | teacher | states | share |",
        "|---|---|---|---|",
        *rows,
    ]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", required=True, help="training runs, comma-separated")
    ap.add_argument("--checkpoint", default="last")
    ap.add_argument("--scenario", default="intersection")
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--seed", type=int, default=10_000)
    ap.add_argument("--teacher", choices=("rule", "predictive"), default="rule")
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    if args.teacher == "rule":
        teacher: Any = RuleTeacher()
    else:
        from telldrive.teachers.predictive import PredictiveTeacher

        teacher = PredictiveTeacher(env_config={})  # the test episodes' config: the default

    def teach(env: Any, scene: Scene, obs: Any) -> int:
        return action_index(env, teacher.advise_one(scene).action)

    ep, seed = args.episodes, args.seed
    ours = _letters(run_episodes(args.scenario, teach, ep, seed, {}, batch=MAX_BATCH))
    lines = [
        f"# Where the student fails and its teacher does not ({args.scenario})",
        "",
        *header(),
        "",
        f"{ep} test episodes (seeds {seed}+k), greedy checkpoints `{args.checkpoint}`, the "
        f"memory-less {args.teacher} teacher: {ours.count('s')} successes, {ours.count('c')} "
        "crashes, "
        f"{ours.count('t')} timeouts. Outcomes: s success, c crash, t timeout.",
        "",
        "| run | student success | student c / teacher s | student t / teacher s | "
        "student s / teacher c or t |",
        "|---|---|---|---|---|",
    ]
    waits: Counter[tuple[str, str]] = Counter()
    approach: Counter[tuple[str, str]] = Counter()
    before_crash: Counter[tuple[str, str]] = Counter()
    for spec in args.runs.split(","):
        run = Path(spec)
        policy, cfg, _, _, _ = load_checkpoint(run / "checkpoints" / args.checkpoint)
        traces: list[EpisodeTrace] = []
        got = run_episodes(
            args.scenario,
            policy_chooser(policy.eval()),
            ep,
            seed,
            cfg.env_config,
            on_episode=traces.append,
            batch=MAX_BATCH,
        )
        theirs = _letters(got)
        by_seed = {t.seed: t for t in traces}
        pairs = Counter(zip(theirs, ours, strict=True))
        for k, (a, b) in enumerate(zip(theirs, ours, strict=True)):
            if (a, b) == ("c", "s"):
                trace = by_seed[seed + k]
                last = list(zip(trace.scenes, trace.actions, strict=True))[-CRASH_WINDOW:]
                for scene, action in last:
                    before_crash[(action, teacher.advise_one(scene).action)] += 1
            if (a, b) != ("t", "s"):
                continue
            trace = by_seed[seed + k]
            for scene, action in zip(trace.scenes, trace.actions, strict=True):
                junction = scene.ego.distance_to_junction
                before = junction is None or junction >= 0
                if not before:
                    continue
                pair = (action, teacher.advise_one(scene).action)
                if scene.ego.speed < WAITING_SPEED:
                    waits[pair] += 1
                else:
                    approach[pair] += 1
        beaten = pairs[("s", "c")] + pairs[("s", "t")]
        lines.append(
            f"| {run_name(run)} | {theirs.count('s')} | {pairs[('c', 's')]} | {pairs[('t', 's')]} "
            f"| {beaten} |"
        )
    lines += _actions_table(
        waits,
        "In the student's timeouts that the teacher drives home: {n} waiting states (slower "
        f"than {WAITING_SPEED:g} m/s, not yet in the junction), by the student's action and "
        "the teacher's advice on the same Scene:",
    )
    lines += _actions_table(
        approach,
        "The same episodes' approach: {n} states before the junction at "
        f"{WAITING_SPEED:g} m/s or more, by the student's action and the teacher's advice on "
        "the same Scene:",
    )
    lines += _actions_table(
        before_crash,
        "In the student's crashes that the teacher avoids: {n} states, the student's last "
        f"{CRASH_WINDOW} decisions before each crash, by the student's action and the teacher's "
        "advice on the same Scene:",
    )
    write(args.out, lines)
    return 0


if __name__ == "__main__":
    sys.exit(main())
