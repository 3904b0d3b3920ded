"""Evaluation episodes one by one against the same episodes simulated as one batch.

    python bench/eval_batched.py --checkpoint runs/base-s0/checkpoints/last \
        --scenarios intersection,merge,highway --out bench/results/eval-batched.md

``telldrive.evaluation.run_episodes`` with ``batch`` (what ``telldrive eval``, the demo, the
trainer's evaluations and ``bench/checkpoints.py`` use) against ``batch=None`` (one env, one
episode after another), for each policy on the same seeds: the checkpoint's student (if
given), the same network at its initial weights, and the rule teacher. Each pair must give the
same episodes (success, crash, steps and return of every one; the script stops otherwise), and
the report gives both wall times and their ratio. The order alternates between repeats, so that
a machine getting busier does not favour one side.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

from _report import header  # bench/ (the script's own folder)

from telldrive.evaluation import MAX_BATCH, make_chooser, policy_chooser, run_episodes
from telldrive.teachers.loop import wilson


def policies(scenario: str, trained: tuple | None, seed: int) -> list[tuple[str, Any, dict]]:
    """The checkpoint's student (``trained``: its policy, config and path, of this scenario),
    the same network at the trainer's initial weights, and the rule teacher."""
    import torch

    from telldrive.driving import make_env
    from telldrive.rl import TrainConfig
    from telldrive.rl.networks import StudentPolicy

    out: list[tuple[str, Any, dict]] = []
    if trained is not None:
        policy, cfg, path = trained
        out.append((f"student ({path})", policy_chooser(policy.eval()), cfg.env_config))
    else:
        cfg = TrainConfig(scenario=scenario)
    env = make_env(scenario, cfg.env_config)
    obs_dim = int(torch.tensor(env.observation_space.shape).prod())
    n_actions = int(env.action_space.n)
    env.close()
    torch.manual_seed(cfg.seed)
    untrained = StudentPolicy(obs_dim, n_actions, cfg.algo, cfg.hidden, cfg.heads, cfg.critic)
    out.append(("untrained policy", policy_chooser(untrained.eval()), cfg.env_config))
    rule, _ = make_chooser("rule", seed)
    out.append(("rule teacher", rule, cfg.env_config))
    return out


def timed(
    scenario: str, choose: Any, episodes: int, seed: int, env: dict, batch: int | None
) -> tuple[float, list[tuple[Any, ...]]]:
    t0 = time.perf_counter()
    results = list(run_episodes(scenario, choose, episodes, seed, env, batch=batch))
    seconds = time.perf_counter() - t0
    return seconds, [(r.success, r.crashed, r.steps, r.episode_return) for r in results]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", type=Path, help="a run's checkpoint (its scenario only)")
    ap.add_argument("--scenarios", default="intersection", help="comma-separated")
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--seed", type=int, default=40000, help="episode k uses seed + k")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()

    trained = None
    if args.checkpoint is not None:
        from telldrive.rl import load_checkpoint

        policy, cfg, _, _, _ = load_checkpoint(args.checkpoint)
        hit = cfg.seeds_overlapping(range(args.seed, args.seed + args.episodes))
        if hit is not None:
            raise SystemExit(f"--seed {args.seed}: overlaps the run's {hit[0]}")
        trained = (policy, cfg, args.checkpoint)
    rows = []
    for scenario in args.scenarios.split(","):
        mine = trained if trained is not None and trained[1].scenario == scenario else None
        for name, choose, env in policies(scenario, mine, args.seed):
            one: list[float] = []
            many: list[float] = []
            for r in range(args.repeats):
                sides = [(None, one), (MAX_BATCH, many)]
                found = {}
                for batch, times in sides if r % 2 == 0 else sides[::-1]:
                    seconds, found[batch] = timed(
                        scenario, choose, args.episodes, args.seed, env, batch
                    )
                    times.append(seconds)
                if found[None] != found[MAX_BATCH]:
                    raise SystemExit(f"{scenario}, {name}: batched episodes differ")
            reference = found[None]
            k = sum(f[0] for f in reference)
            rows.append((scenario, name, k, min(one), min(many)))
            print(rows[-1], file=sys.stderr)

    lines = [
        "# Evaluation episodes: one by one and as one batch",
        "",
        *header(),
        "",
        f"{args.episodes} greedy episodes per policy on seeds {args.seed}+k, "
        f"`telldrive.evaluation.run_episodes` with `batch=None` and with `batch={MAX_BATCH}`; "
        f"the fastest of {args.repeats} repeats (alternating order). Every pair gave the same "
        "episodes: success, crash, steps and return of each.",
        "",
        "| scenario | policy | success [95% interval] | one by one (s) | batched (s) | speed-up |",
        "|---|---|---:|---:|---:|---:|",
    ]
    n = args.episodes
    for scenario, name, k, a, b in rows:
        low, high = wilson(k, n)
        rate = f"{k}/{n}, {k / n:.0%} [{low:.0%}, {high:.0%}]"
        lines.append(f"| {scenario} | {name} | {rate} | {a:.1f} | {b:.1f} | {a / b:.2f}x |")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
