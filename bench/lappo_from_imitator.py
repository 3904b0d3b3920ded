"""la-ppo that starts from the imitator instead of a random network: does RL improve on
imitation when it starts there?

    python bench/lappo_from_imitator.py --dagger-run runs/dagger/rule-intersection-s0-5274745b \\
        --seed 0 [--steps 30000] --out runs/lappo-imitator-s0 \\
        --log bench/results/dagger/lappo-from-imitator/seed0/result.json

The imitator is refitted from the DAgger run's labels (``bench/dagger.py``: the same fit, seed
and epochs, so it is the run's last student). la-ppo then trains as the experiment cells of
``experiments/lappo-rule-vc2-3e4.yaml`` do (16 envs, curve points every 1600 steps on 5 episodes
of seeds 10100+k, the rule teacher for the first 10% of the steps, in-process reflection), with
the DAgger run's observation, from the imitator's weights: f_S, f_T, the fusion, pi and
pi_hat_T as fitted, the value and Q_hat_T heads as initialised (``--steps 100000 --eval-every
500``: as ``experiments/lappo-rule-vc2-1e5.yaml``). The last policy is tested on the cells' 100
test episodes (seeds 10000+k) and on the held-out traffic; ``--log`` is written as a cell's
``result.json``, for ``bench/pair_cells.py``, with the imitator's own tests beside.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
from _report import command, versions  # bench/ (the script's own folder)
from dagger import fit, test  # bench/

from telldrive.driving import deep_merge
from telldrive.experiments.config import HELDOUT_TRAFFIC
from telldrive.rl import TrainConfig
from telldrive.rl.trainer import Trainer


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--dagger-run", type=Path, required=True, help="a bench/dagger.py run")
    ap.add_argument("--seed", type=int, required=True, help="the training run's seed")
    ap.add_argument("--steps", type=int, default=30_000)
    ap.add_argument(
        "--eval-every",
        type=int,
        default=1600,
        help="env steps between curve points (the in-process reflection reflects on them): "
        "1600 as experiments/lappo-rule-vc2-3e4.yaml, 500 as lappo-rule-vc2-1e5.yaml",
    )
    ap.add_argument("--out", type=Path, required=True, help="the training run (must not exist)")
    ap.add_argument("--log", type=Path, required=True, help="the cell-format result (JSON)")
    args = ap.parse_args(argv)
    if args.out.exists():
        ap.error(f"--out: {args.out} exists; a run is never overwritten")
    state = json.loads((args.dagger_run / "state.json").read_text())
    setup = state["setup"]
    observed = setup.get("env_config", {})
    with np.load(args.dagger_run / "labels.npz", allow_pickle=False) as z:
        obs, actions = z["obs"], z["actions"]
    cfg = TrainConfig(
        scenario=setup["scenario"],
        algo="la-ppo",
        steps=args.steps,
        seed=args.seed,
        num_envs=16,
        env_config=observed,
        eval_every=args.eval_every,
        eval_episodes=5,
        eval_seed=10_100,
    )
    trainer = Trainer(cfg, args.out, progress=False)
    imitator = fit(obs, actions, len(trainer.names), setup["fit_seed"], setup["epochs"])
    missing, unexpected = trainer.policy.load_state_dict(imitator.state_dict(), strict=True)
    assert not missing and not unexpected
    scenario, seed, n = setup["scenario"], setup["test_seed"], setup["test_episodes"]
    heldout = deep_merge(observed, HELDOUT_TRAFFIC[scenario])
    start = {
        "final": test(imitator, scenario, n, seed, observed),
        "heldout": test(imitator, scenario, n, seed, heldout),
    }
    t0 = time.perf_counter()
    trainer.train()
    train_s = time.perf_counter() - t0
    policy = trainer.policy.eval()
    got = {
        "final": test(policy, scenario, n, seed, observed),
        "heldout": test(policy, scenario, n, seed, heldout),
    }

    def cell(letters: str) -> dict[str, object]:
        return {
            "seed": seed,
            "episodes": len(letters),
            "success_rate": letters.count("s") / len(letters),
            "crash_rate": letters.count("c") / len(letters),
            "timeout_rate": letters.count("t") / len(letters),
            "outcomes": letters,
        }

    result = {
        "command": command(),
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        "versions": versions(),
        "dagger_run": setup,
        "labelled_states": int(actions.size),
        "train_config": cfg.model_dump(),
        "train_s": round(train_s, 1),
        "seed": args.seed,
        "imitator": {k: cell(v) for k, v in start.items()},
        "final": cell(got["final"]),
        "heldout": cell(got["heldout"]),
    }
    args.log.parent.mkdir(parents=True, exist_ok=True)
    args.log.write_text(json.dumps(result, indent=1) + "\n")
    print(
        f"seed {args.seed}: imitator {start['final'].count('s')}/{n} -> la-ppo "
        f"{got['final'].count('s')}/{n} (held out {start['heldout'].count('s')} -> "
        f"{got['heldout'].count('s')}), {train_s:.0f} s"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
