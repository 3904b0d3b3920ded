"""Distillation alone: pi_hat_T's agreement with the rule teacher on held-out scenes.

    python bench/distillation.py --scenario intersection --train-episodes 100,300,900

Train states: the teacher drives seeds 0.. with 20% random actions; held-out: the teacher
drives seeds 100000.. without noise. Writes bench/results/distillation-<scenario>.md.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from pathlib import Path

import torch
from _report import header  # bench/ (the script's own folder)

from telldrive.rl import distill


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="intersection")
    ap.add_argument("--train-episodes", default="100,300,900")
    ap.add_argument("--test-episodes", type=int, default=100)
    ap.add_argument("--epsilon", type=float, default=0.2)
    ap.add_argument("--epochs", type=int, default=60)
    ap.add_argument("--output", default=None)
    ap.add_argument("--save", default=None, help="also write the labelled states (npz)")
    ap.add_argument(
        "--env-config", default="{}", help="env overrides as JSON, e.g. '{\"ego_state\": true}'"
    )
    args = ap.parse_args()
    torch.set_num_threads(1)
    sizes = [int(x) for x in args.train_episodes.split(",")]
    t0 = time.perf_counter()
    env_config = json.loads(args.env_config)
    test = distill.collect(args.scenario, args.test_episodes, 100_000, env_config=env_config)
    train_all = distill.collect(
        args.scenario, max(sizes), 0, epsilon=args.epsilon, env_config=env_config
    )
    if args.save:
        distill.save(
            Path(args.save),
            train_all,
            test,
            {
                "scenario": args.scenario,
                "env_config": env_config,
                "train": {"episodes": max(sizes), "seed": 0, "epsilon": args.epsilon},
                "test": {"episodes": args.test_episodes, "seed": 100_000, "epsilon": 0.0},
                "command": shlex.join(["python", *sys.argv]),
            },
        )
    rows = []
    for n in sizes:
        # Episodes are collected in seed order, so the first states are the first episodes.
        k = int(len(train_all) * n / max(sizes))
        part = distill.Labelled(train_all.obs[:k], train_all.actions[:k], train_all.probs[:k])
        policy = distill.fit(part, epochs=args.epochs)
        rows.append(
            (n, len(part), distill.agreement(policy, part), distill.agreement(policy, test))
        )
        print(rows[-1], flush=True)
    suffix = "-ego" if env_config.get("ego_state") else ""
    out = Path(args.output or f"bench/results/distillation-{args.scenario}{suffix}.md")
    lines = [
        f"# Distillation: pi_hat_T vs the rule teacher ({args.scenario})",
        "",
        *header(),
        f"Wall time: {time.perf_counter() - t0:.0f} s",
        "",
        f"Held-out: {len(test)} states from {args.test_episodes} episodes the teacher drives"
        f" (seeds 100000..); always answering the most frequent label agrees on"
        f" {test.majority_share():.1%}.",
        f"Observation: {test.obs.shape[1]} features"
        f" ({'Kinematics + ego-state rows' if suffix else 'Kinematics'}); env overrides"
        f" `{args.env_config}`.",
        f"Train: the teacher drives with {args.epsilon:.0%} random actions; f_T + pi_hat_T"
        f" (MLP 128x128) trained with the distillation loss alone, {args.epochs} epochs.",
        "",
        "| train episodes | labelled states | train agreement | held-out agreement |",
        "|---|---|---|---|",
        *[f"| {n} | {m} | {a:.1%} | {b:.1%} |" for n, m, a, b in rows],
        "",
    ]
    out.write_text("\n".join(lines))
    print(out)


if __name__ == "__main__":
    main()
