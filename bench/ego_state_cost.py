"""What the ego-state observation costs per env step: the same envs with and without it.

    python bench/ego_state_cost.py --steps 150 --rounds 2

Random actions from a seeded generator; best of the rounds per variant (interleaved).
Writes bench/results/ego-state-cost.md.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from _report import header  # bench/ (the script's own folder)

from telldrive.driving import make_env


def ms_per_step(scenario: str, ego_state: bool, steps: int) -> float:
    env = make_env(scenario, {"ego_state": ego_state}, seed=1)
    env.reset(seed=1)
    rng = np.random.default_rng(0)
    t0 = time.perf_counter()
    for _ in range(steps):
        _, _, terminated, truncated, _ = env.step(int(rng.integers(5)))
        if terminated or truncated:
            env.reset()
    env.close()
    return (time.perf_counter() - t0) / steps * 1e3


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=150)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--output", default="bench/results/ego-state-cost.md")
    a = ap.parse_args()
    rows = []
    for scenario in ("intersection", "merge", "highway"):
        best = {False: float("inf"), True: float("inf")}
        for _ in range(a.rounds):
            for ego in (False, True):
                best[ego] = min(best[ego], ms_per_step(scenario, ego, a.steps))
        plain, ego = best[False], best[True]
        rows.append(
            f"| {scenario} | {plain:.1f} | {ego:.1f} | +{ego - plain:.1f} | {ego / plain:.2f}x |"
        )
        print(rows[-1], flush=True)
    text = "\n".join(
        [
            "# Cost of the ego-state observation per env step",
            "",
            *header(),
            "",
            "| scenario | plain ms/step | ego_state ms/step | difference ms | ratio |",
            "|---|---|---|---|---|",
            *rows,
            "",
            "The difference is building the step's Scene (conflicts and gaps for every vehicle",
            "within 120 m); with `ego_state` that Scene is then reused for teacher labels and",
            "evaluation metrics, which build it anyway, so la-ppo's guided steps and evaluation",
            "pay it once.",
            "",
        ]
    )
    Path(a.output).write_text(text)


if __name__ == "__main__":
    main()
