"""Trainer throughput: ours (v-ppo, la-ppo) vs Stable-Baselines3 PPO, same env, hparams, envs.

    python bench/train_throughput.py --scenario intersection --steps 3200 --num-envs 2

Writes bench/results/train-throughput.md. The envs dominate: the ratio to SB3 is the number to
read, measured in the same run since this machine is shared.
"""

from __future__ import annotations

import argparse
import datetime as dt
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import torch


def run_sb3(scenario: str, steps: int, num_envs: int, seed: int) -> dict[str, float]:
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import SubprocVecEnv

    from telldrive.driving import make_env

    venv = make_vec_env(
        lambda: make_env(scenario), n_envs=num_envs, seed=seed, vec_env_cls=SubprocVecEnv
    )
    model = PPO(
        "MlpPolicy",
        venv,
        learning_rate=5e-4,
        n_steps=1600 // num_envs,
        batch_size=128,
        n_epochs=10,
        gamma=0.99,
        clip_range=0.2,
        policy_kwargs={"net_arch": [128, 128]},
        seed=seed,
        device="cpu",
        verbose=0,
    )
    t0 = time.perf_counter()
    model.learn(total_timesteps=steps)
    wall = time.perf_counter() - t0
    venv.close()
    return {"sps": model.num_timesteps / wall, "wall_s": wall, "learn_share": float("nan")}


def run_ours(scenario: str, algo: str, steps: int, num_envs: int, seed: int) -> dict[str, float]:
    from telldrive.rl import TrainConfig
    from telldrive.rl.trainer import Trainer

    cfg = TrainConfig(
        scenario=scenario,  # type: ignore[arg-type]
        algo=algo,  # type: ignore[arg-type]
        steps=steps,
        num_envs=num_envs,
        seed=seed,
        eval_every=10**9,  # evaluation is not training throughput
        eval_episodes=1,
    )
    with tempfile.TemporaryDirectory() as d:
        trainer = Trainer(cfg, Path(d), progress=False)
        t0 = time.perf_counter()
        trainer._maybe_evaluate = lambda: None  # type: ignore[method-assign]
        state = trainer.train()
        wall = time.perf_counter() - t0
    return {"sps": state.global_step / wall, "wall_s": wall, "learn_share": state.learn_s / wall}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenario", default="intersection")
    ap.add_argument("--steps", type=int, default=3200)
    ap.add_argument("--num-envs", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="bench/results/train-throughput.md")
    a = ap.parse_args()
    torch.set_num_threads(1)
    rows = {
        "sb3-ppo": run_sb3(a.scenario, a.steps, a.num_envs, a.seed),
        "v-ppo (ours)": run_ours(a.scenario, "v-ppo", a.steps, a.num_envs, a.seed),
        "la-ppo (ours)": run_ours(a.scenario, "la-ppo", a.steps, a.num_envs, a.seed),
    }
    base = rows["sb3-ppo"]["sps"]
    lines = [
        "| trainer | steps/s | ratio to SB3 | learning share of wall time | wall s |",
        "|---|---|---|---|---|",
    ]
    for name, r in rows.items():
        share = "-" if r["learn_share"] != r["learn_share"] else f"{r['learn_share']:.1%}"
        lines.append(
            f"| {name} | {r['sps']:.1f} | {r['sps'] / base:.2f}x | {share} | {r['wall_s']:.0f} |"
        )
    table = "\n".join(lines)
    print(table)
    text = f"""# Trainer throughput vs Stable-Baselines3 PPO

Command: `python {" ".join(sys.argv)}`
Date: {dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC")}
Machine: {platform.machine()}, {os.cpu_count()} cores; torch {torch.__version__}, 1 thread

Scenario {a.scenario}, {a.steps} steps, {a.num_envs} subprocess envs, rollout 1600, minibatch 128,
10 epochs, lr 5e-4, MLP 128x128 for every trainer; no evaluation during the timed runs.
la-ppo includes building a Scene per step and the rule teacher's advice in its first 10%.

{table}
"""
    Path(a.out).write_text(text)


if __name__ == "__main__":
    main()
