"""Checkpoints of training runs on test episodes, paired: success per checkpoint, and the paired
difference between two of them on the same episodes, pooled over the pairs.

    python bench/checkpoints.py --a runs/sel-s0:best,runs/sel-s1:best \
        --b runs/sel-s0:last,runs/sel-s1:last --seeds 999,50000 --episodes 100 --out X.md

``--a`` and ``--b`` name checkpoints as RUN:NAME (``RUN/checkpoints/NAME``), paired in order:
two checkpoints of one run (best against last), or of two runs (one setting against another,
seed for seed).

Each (run, checkpoint, seed set) is evaluated once, greedily, batched (the same episodes as one
by one), and its per-episode outcomes kept in ``<run>/test-<checkpoint>-<seed>-<n>.json``; a
second invocation reuses them. With ``--sample-a SEED``, ``--a``'s policies draw each action
from their distribution instead, from a generator seeded per test set (reproducible for the
same batch size, which sets the order of the draws and is part of the file's name:
``...-<n>-sample<SEED>-batch<B>.json``). The test seeds (``--seeds``: episode k of a set uses
seed + k) must not overlap the run's evaluation, reflection-validation or selection seeds: the
script refuses them.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from _report import header, run_name  # bench/ (the script's own folder)

from telldrive.evaluation import MAX_BATCH, policy_chooser, run_episodes
from telldrive.rl import load_checkpoint
from telldrive.teachers.loop import Outcome, paired, wilson


def outcomes(
    run: Path, name: str, seed: int, episodes: int, sample: int | None = None
) -> list[Outcome]:
    """``sample``: actions drawn from the policy's distribution, from a generator seeded with
    ``sample + seed`` (None: greedy)."""
    how = "" if sample is None else f"-sample{sample}-batch{MAX_BATCH}"
    cache = run / f"test-{name}-{seed}-{episodes}{how}.json"
    if cache.exists():
        return [Outcome(**o) for o in json.loads(cache.read_text())]
    policy, cfg, _, _, _ = load_checkpoint(run / "checkpoints" / name)
    tests = range(seed, seed + episodes)
    if (hit := cfg.seeds_overlapping(tests)) is not None:
        field, seen = hit
        raise SystemExit(f"--seeds {seed}: overlaps {run}'s {field} {seen.start}-{seen.stop - 1}")
    if sample is None:
        chooser = policy_chooser(policy.eval())
    else:
        import torch

        gen = torch.Generator().manual_seed(sample + seed)
        chooser = policy_chooser(policy.eval(), deterministic=False, generator=gen)
    run_ = run_episodes(cfg.scenario, chooser, episodes, seed, cfg.env_config, batch=MAX_BATCH)
    found = [Outcome(seed + k, r.success, r.crashed, r.steps) for k, r in enumerate(run_)]
    cache.write_text(json.dumps([o.__dict__ for o in found]))
    return found


def rate(found: list[Outcome]) -> str:
    k, n = sum(o.success for o in found), len(found)
    low, high = wilson(k, n)
    crashes = sum(o.crashed for o in found) / n
    timeouts = sum(not o.success and not o.crashed for o in found) / n
    return f"{k / n:.1%} [{low:.1%}, {high:.1%}], {crashes:.0%} / {timeouts:.0%}"


def checkpoint(spec: str) -> tuple[Path, str]:
    run, sep, name = spec.rpartition(":")
    if not sep or not run or not name:
        raise SystemExit(f"expected RUN:CHECKPOINT, got {spec!r}")
    return Path(run), name


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--a", required=True, help="checkpoints RUN:NAME, comma-separated")
    ap.add_argument("--b", required=True, help="as many, paired in order with --a (a - b)")
    ap.add_argument("--label-a", default="a")
    ap.add_argument("--label-b", default="b")
    ap.add_argument("--seeds", default="999,50000", help="first seed of each test set")
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument(
        "--sample-a",
        type=int,
        default=None,
        metavar="SEED",
        help="--a's policies draw their actions from their distribution (seeded); else greedy",
    )
    ap.add_argument("--title", default="Checkpoints on test episodes")
    ap.add_argument("--out", required=True)
    args = ap.parse_args()
    side_a = [checkpoint(x) for x in args.a.split(",")]
    side_b = [checkpoint(x) for x in args.b.split(",")]
    if len(side_a) != len(side_b):
        ap.error(f"--a names {len(side_a)} checkpoints and --b {len(side_b)}: pair them")
    a, b = args.label_a, args.label_b
    seeds = [int(s) for s in args.seeds.split(",")]
    lines = [f"# {args.title}", "", *header(), ""]
    policies = (
        "Greedy policies"
        if args.sample_a is None
        else f"{a}: actions sampled from the policy (generator seed {args.sample_a} + the test "
        f"set's first seed); {b}: greedy policies"
    )
    lines += [
        f"{policies}, {args.episodes} episodes per checkpoint and test set (episode k: seed",
        "+ k), batched. Success [95% Wilson interval], then crash / timeout rates. The difference",
        f"{a} - {b} is paired on the same episodes, with its 95% interval.",
        "",
        f"| {a} | {b} | test seeds | {a} | {b} | {a} - {b} |",
        "|---|---|---|---|---|---|",
    ]
    for seed in seeds:
        pool_a: list[Outcome] = []
        pool_b: list[Outcome] = []
        for (run_a, name_a), (run_b, name_b) in zip(side_a, side_b, strict=True):
            oa = outcomes(run_a, name_a, seed, args.episodes, args.sample_a)
            ob = outcomes(run_b, name_b, seed, args.episodes)
            pool_a += oa
            pool_b += ob
            d, (low, high) = paired(oa, ob)
            diff = f"{d:+.1%} [{low:+.1%}, {high:+.1%}]"
            lines.append(
                f"| {run_name(run_a)}:{name_a} | {run_name(run_b)}:{name_b} | {seed}+k "
                f"| {rate(oa)} | {rate(ob)} | {diff} |"
            )
        d, (low, high) = paired(pool_a, pool_b)
        lines.append(
            f"| **{len(side_a)} pooled** | | {seed}+k | **{rate(pool_a)}** | **{rate(pool_b)}** "
            f"| **{d:+.1%} [{low:+.1%}, {high:+.1%}]** |"
        )
    text = "\n".join(lines) + "\n"
    Path(args.out).write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
