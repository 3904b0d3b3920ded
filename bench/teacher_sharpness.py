"""How sure each offline teacher's advice is, on the same states: the target that la-ppo's KL
term holds its student to while the teacher guides.

    python bench/teacher_sharpness.py --episodes 20 --out bench/results/teacher-sharpness.md

The rule teacher drives the intersection (seeds 880000 + k); in each of its states both the rule
teacher and the predictive teacher (each ``--others-p`` in turn: the probability it leaves to
each offered action other than its choice, ``RuleParams.predict_others_p``) advise on the same
Scene. Reported per teacher: the mean entropy of its advice's probabilities (nats), how often
it advises each action, and how often it agrees with the rule teacher.
"""

from __future__ import annotations

import argparse
import time
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
from _report import header, write  # bench/ (the script's own folder)

from telldrive.driving import make_env
from telldrive.driving.actions import action_index
from telldrive.driving.scene import scene_from_env
from telldrive.teachers import RuleTeacher
from telldrive.teachers.params import DEFAULT_PARAMS
from telldrive.teachers.predictive import PredictiveTeacher

SEED = 880_000
ACTIONS = ("slow_down", "cruise", "speed_up")


def entropy(probabilities: dict[str, float]) -> float:
    p = np.array([v for v in probabilities.values() if v > 0])
    return float(-(p * np.log(p)).sum())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument(
        "--others-p", default="0.05,0.15", help="predict_others_p values, comma-separated"
    )
    ap.add_argument("--out", default="bench/results/teacher-sharpness.md")
    args = ap.parse_args()
    if args.episodes < 1:
        ap.error("--episodes must be at least 1")
    try:
        values = [float(x) for x in args.others_p.split(",")]
        params = [DEFAULT_PARAMS.changed(predict_others_p=v) for v in values]
    except ValueError as exc:
        ap.error(f"--others-p: {exc}")
    t0 = time.time()
    rule = RuleTeacher()
    teachers: dict[str, Any] = {"rule": rule}
    for v, p in zip(values, params, strict=True):
        teachers[f"predictive, others_p {v:g}"] = PredictiveTeacher(env_config={}, params=p)
    ent: dict[str, list[float]] = {k: [] for k in teachers}
    acts: dict[str, Counter[str]] = {k: Counter() for k in teachers}
    agree: Counter[str] = Counter()
    states = 0
    env = make_env("intersection", {})
    for seed in range(SEED, SEED + args.episodes):
        env.reset(seed=seed)
        done = False
        while not done:
            scene = scene_from_env(env.unwrapped)
            advice = {k: t.advise_one(scene) for k, t in teachers.items()}
            for k, a in advice.items():
                ent[k].append(entropy(a.probabilities))
                acts[k][a.action] += 1
                agree[k] += a.action == advice["rule"].action
            states += 1
            _, _, term, trunc, _ = env.step(action_index(env, advice["rule"].action))
            done = term or trunc
    env.close()
    lines = ["# How sure the offline teachers' advice is, on the same states", "", *header("  ")]
    lines += [
        "",
        f"States: the {states} decisions of the rule teacher's {args.episodes} intersection "
        f"episodes (seeds {SEED}+k); every teacher advises on each of them. Entropy of the "
        "advice's probabilities in nats (a uniform choice of 3 actions: 1.10).",
        "",
        "| teacher | mean entropy | median | " + " | ".join(ACTIONS) + " | agrees with rule |",
        "|---|---|---|" + "---|" * len(ACTIONS) + "---|",
    ]
    for k in teachers:
        share = " | ".join(f"{acts[k][a] / states:.0%}" for a in ACTIONS)
        lines.append(
            f"| {k} | {np.mean(ent[k]):.3f} | {np.median(ent[k]):.3f} | {share} | "
            f"{agree[k] / states:.0%} |"
        )
    lines += ["", f"Wall time: {time.time() - t0:.0f} s."]
    write(Path(args.out), lines)


if __name__ == "__main__":
    main()
