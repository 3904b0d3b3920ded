"""What la-ppo's in-process teacher loop costs per training step: the same run with it on and off.

    python bench/loop_cost.py --scenario intersection --iterations 7

Runs the first ``--iterations`` rollouts of ``telldrive train --scenario S --algo la-ppo
--steps 100000`` (default settings: the teacher labels the first 10% of the steps, evaluations
every 500 steps) twice, with ``reflect_local`` on and off, in this process, one after the other
(the order alternates over ``--rounds``). Writes bench/results/loop-cost.md.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from _report import header  # bench/ (the script's own folder)

from telldrive.rl.config import TrainConfig
from telldrive.rl.trainer import Trainer


def run(scenario: str, iterations: int, local: bool) -> tuple[float, int, dict[str, int]]:
    cfg = TrainConfig(scenario=scenario, algo="la-ppo", steps=100_000, reflect_local=local)  # type: ignore[arg-type]
    with tempfile.TemporaryDirectory() as tmp:
        trainer = Trainer(cfg, Path(tmp) / "run", progress=False)
        t0 = time.perf_counter()
        state = trainer.train(max_iterations=iterations)
        return time.perf_counter() - t0, state.global_step, dict(state.reflect_counts)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="intersection")
    ap.add_argument("--iterations", type=int, default=7)
    ap.add_argument("--rounds", type=int, default=1)
    ap.add_argument("--out", default="bench/results/loop-cost.md")
    args = ap.parse_args()
    if args.iterations < 1 or args.rounds < 1:
        ap.error("--iterations and --rounds must be at least 1")
    times: dict[bool, list[float]] = {True: [], False: []}
    steps, counts = 0, {}
    for r in range(args.rounds):
        for local in (True, False) if r % 2 == 0 else (False, True):
            wall, steps, c = run(args.scenario, args.iterations, local)
            times[local].append(wall)
            if local:
                counts = c
            print(f"reflect_local={local}: {wall:.1f} s for {steps} steps", flush=True)
    on, off = min(times[True]), min(times[False])
    HEADER = "\n".join(header())
    text = f"""# What the in-process teacher loop costs per training step

{HEADER}

The first {args.iterations} rollouts ({steps} steps) of `telldrive train --scenario
{args.scenario} --algo la-ppo --steps 100000` (defaults: 2 envs, the teacher labels the first
10,000 steps, 5 evaluation episodes every 500 steps), with `reflect_local` on and off, best of
{args.rounds} per setting, in one process one after the other. This window holds the whole
teacher phase, where the loop costs most: every label reads memory, every guided rollout writes
new scenes, and teacher lessons are validated.

| reflect_local | wall time | steps/s | per step |
|---|---|---|---|
| off | {off:.1f} s | {steps / off:.1f} | {1000 * off / steps:.2f} ms |
| on | {on:.1f} s | {steps / on:.1f} | {1000 * on / steps:.2f} ms |

The loop costs {1000 * (on - off) / steps:+.2f} ms per step here ({on / off:.2f}x the wall time
without it). What it did: {counts}.
"""
    Path(args.out).write_text(text)
    print(text)


if __name__ == "__main__":
    main()
