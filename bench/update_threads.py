"""The PPO update with 1 torch thread against 2, on the same rollout, same start.

    python bench/update_threads.py --scenario intersection --rounds 5 \
        --out bench/results/update-threads.md

During the update the trainer's env worker waits (its half of the envs is stepped only in
rollouts), so a second core is idle. This measures what a second torch thread buys there, on a
real rollout (a la-ppo Trainer's first, guided rollout of 1600 steps and its D_T), and whether
the update's result depends on the thread count: the same policy, optimizer and RNG, updated
once with each, must give the same parameters (bit for bit here; on another CPU the BLAS may
split the work otherwise).
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import torch
from _report import header  # bench/ (the script's own folder)

from telldrive.rl import TrainConfig
from telldrive.rl.trainer import Trainer, ppo_update


class _Captured(Exception):
    pass


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="intersection")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--out", type=Path)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        cfg = TrainConfig(scenario=args.scenario, algo="la-ppo", steps=16000, seed=0)
        trainer = Trainer(cfg, Path(tmp) / "run", progress=False, handle_signals=False)
        got: dict[str, Any] = {}

        def capture(ro: Any, adv: Any, returns: Any, rng: Any) -> dict[str, float]:
            # the first update's inputs, as the trainer hands them over; then stop the run
            got.update(ro=ro, adv=adv, returns=returns, rng=copy.deepcopy(rng))
            got.update(
                policy=copy.deepcopy(trainer.policy),
                opt=copy.deepcopy(trainer.optimizer.state_dict()),
                state=copy.deepcopy(trainer.state),
                data=copy.deepcopy(trainer.teacher_data),
            )
            raise _Captured

        trainer._update = capture  # type: ignore[method-assign]
        with contextlib.suppress(_Captured):
            trainer.train()
        times: dict[int, list[float]] = {1: [], 2: []}
        params: dict[int, list[torch.Tensor]] = {}
        for _ in range(args.rounds):
            for threads in (1, 2):
                policy = copy.deepcopy(got["policy"])
                opt = torch.optim.Adam(policy.parameters(), lr=cfg.learning_rate, eps=1e-5)
                opt.load_state_dict(copy.deepcopy(got["opt"]))
                st = copy.deepcopy(got["state"])
                rng = copy.deepcopy(got["rng"])
                torch.set_num_threads(threads)
                t0 = time.perf_counter()
                ppo_update(
                    policy, opt, cfg, st, got["data"], got["ro"], got["adv"], got["returns"],
                    rng,
                )  # fmt: skip
                times[threads].append(time.perf_counter() - t0)
                params[threads] = [p.detach().clone() for p in policy.parameters()]
        torch.set_num_threads(1)
        pairs = list(zip(params[1], params[2], strict=True))
        same = all(torch.equal(a, b) for a, b in pairs)
        worst = max((a - b).abs().max().item() for a, b in pairs)
    m1, m2 = statistics.median(times[1]), statistics.median(times[2])
    lines = [
        "# The PPO update: 1 torch thread vs 2",
        "",
        *header(),
        "",
        f"Scenario {args.scenario}, la-ppo, the first (guided) rollout of 1600 steps, D_T "
        f"holding its labels; {cfg.epochs} epochs of minibatches of {cfg.batch_size}, the KL "
        f"and distillation terms on as many D_T states; {args.rounds} rounds, interleaved; "
        "medians.",
        "",
        "| threads | update (s) | ratio |",
        "|---|---:|---:|",
        f"| 1 | {m1:.3f} | 1.00x |",
        f"| 2 | {m2:.3f} | {m1 / m2:.2f}x |",
        "",
        "Same parameters after the update with 1 and 2 threads: "
        + ("yes, bit for bit." if same else f"no (largest difference {worst:.3g})."),
        "",
    ]
    text = "\n".join(lines)
    print(text)
    if args.out:
        args.out.write_text(text)


if __name__ == "__main__":
    main()
