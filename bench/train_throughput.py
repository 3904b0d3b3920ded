"""Trainer throughput: ours (v-ppo, la-ppo) vs Stable-Baselines3 PPO, same env, hparams, envs.

    python bench/train_throughput.py --scenario intersection --steps 3200 --la-steps 4800 \\
        --num-envs 2 --rounds 3

Every round runs SB3 (on our env and on highway-env's stock simulation), v-ppo and la-ppo one
after the other (the order rotates from round to
round) and the table shows medians over rounds; the ratio to SB3 is the median of the per-round
ratios, since this machine is shared and its load drifts. Each run is timed end to end: build the
envs and the model, train, close the envs; evaluation is off.

la-ppo: the teacher labels whole rollouts while ``global_step < teacher_fraction * steps``, so in
a short run the guided share is far from a real run's 10%. Its run (``--la-steps``, 3 rollouts
by default, the first guided) is split into the guided rollout and the unguided ones (timed per
iteration), and "la-ppo, 10% guided" weights them as a real run does: 10% of the steps guided.

CPU ms per step adds the main process and the env workers: it is much less sensitive to the
machine's load than steps/s and shows the work each trainer does per env step.

Writes bench/results/train-throughput.md.
"""

from __future__ import annotations

import argparse
import functools
import multiprocessing
import os
import resource
import statistics
import tempfile
import time
import warnings
from pathlib import Path
from typing import Any

import torch
from _report import header  # bench/ (the script's own folder)

Row = dict[str, float]


def _cpu_s() -> tuple[float, float]:
    """CPU seconds (user + system) of this process and of its reaped children."""
    me = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime, kids.ru_utime + kids.ru_stime


def _workers_cpu_s() -> float:
    """CPU seconds so far of this process's live multiprocessing children (the env workers)."""
    tick, total = os.sysconf("SC_CLK_TCK"), 0.0
    for proc in multiprocessing.active_children():
        try:
            with open(f"/proc/{proc.pid}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
        except OSError:
            continue
        total += (int(fields[11]) + int(fields[12])) / tick  # utime, stime
    return total


def _row(steps: int, wall: float, learn: float, cpu0: tuple[float, float]) -> Row:
    cpu1 = _cpu_s()
    main, workers = cpu1[0] - cpu0[0], cpu1[1] - cpu0[1]
    return {
        "sps": steps / wall,
        "wall_s": wall,
        "learn_share": learn / wall,
        "cpu_ms": 1e3 * (main + workers) / steps,
        "main_cpu_ms": 1e3 * main / steps,
    }


def run_sb3(scenario: str, steps: int, num_envs: int, seed: int, stock: bool = False) -> Row:
    """SB3 PPO on our env; ``stock``: on highway-env's own simulation (``simulation: stock``,
    the same scenario and observation, upstream's vehicle and road code each step)."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import SubprocVecEnv

    from telldrive.driving import make_env

    class LearnTimer(BaseCallback):
        """Learning time: from the end of a rollout to the start of the next (or the end)."""

        def __init__(self) -> None:
            super().__init__()
            self.learn_s = 0.0
            self.rollout_end: float | None = None

        def _on_rollout_start(self) -> None:
            if self.rollout_end is not None:
                self.learn_s += time.perf_counter() - self.rollout_end
            self.rollout_end = None

        def _on_rollout_end(self) -> None:
            self.rollout_end = time.perf_counter()

        def _on_step(self) -> bool:
            return True

    cpu0, t0 = _cpu_s(), time.perf_counter()
    venv = make_vec_env(
        lambda: make_env(scenario, {"simulation": "stock"} if stock else None),
        n_envs=num_envs,
        seed=seed,
        vec_env_cls=SubprocVecEnv,
        vec_env_kwargs={"start_method": "fork"},  # as ours; and its CPU time is ours to count
    )
    model = PPO(
        "MlpPolicy",
        venv,
        learning_rate=5e-4,
        n_steps=1600 // num_envs,
        batch_size=128,
        n_epochs=10,
        gamma=0.99,
        gae_lambda=0.95,
        clip_range=lambda progress: 0.2 * progress,  # ours decays linearly from 0.2 too
        ent_coef=0.01,
        vf_coef=0.5,
        max_grad_norm=0.5,
        policy_kwargs={"net_arch": [128, 128]},
        seed=seed,
        device="cpu",
        verbose=0,
    )
    timer = LearnTimer()
    model.learn(total_timesteps=steps, callback=timer)
    if timer.rollout_end is not None:
        timer.learn_s += time.perf_counter() - timer.rollout_end
    venv.close()
    return _row(model.num_timesteps, time.perf_counter() - t0, timer.learn_s, cpu0)


def run_ours(
    scenario: str, algo: str, steps: int, num_envs: int, seed: int, local: int
) -> tuple[Row, list[dict[str, Any]]]:
    """The run's row and per-iteration timings (seconds, learning seconds, guided or not)."""
    from telldrive.rl import TrainConfig
    from telldrive.rl import trainer as trainer_mod

    cfg = TrainConfig(
        scenario=scenario,  # type: ignore[arg-type]
        algo=algo,  # type: ignore[arg-type]
        steps=steps,
        num_envs=num_envs,
        seed=seed,
        eval_every=10**9,  # evaluation is not training throughput
        eval_episodes=1,
    )
    iterations: list[dict[str, Any]] = []
    make_vector_env = trainer_mod.make_vector_env
    trainer_mod.make_vector_env = functools.partial(make_vector_env, local=local)
    try:
        with tempfile.TemporaryDirectory() as d:
            cpu0, t0 = _cpu_s(), time.perf_counter()
            trainer = trainer_mod.Trainer(cfg, Path(d), progress=False)
            trainer._maybe_evaluate = lambda: None  # type: ignore[method-assign]
            iteration = trainer._iteration

            def timed(rollouts: Any) -> dict[str, Any] | None:
                st = trainer.state
                guided = algo == "la-ppo" and st.global_step < cfg.teacher_steps
                step0, learn0, s0 = st.global_step, st.learn_s, time.perf_counter()
                cpu0 = time.process_time() + _workers_cpu_s()
                record = iteration(rollouts)
                iterations.append(
                    {
                        "steps": st.global_step - step0,
                        "s": time.perf_counter() - s0,
                        "cpu_s": time.process_time() + _workers_cpu_s() - cpu0,
                        "learn_s": st.learn_s - learn0,
                        "guided": guided,
                    }
                )
                return record

            trainer._iteration = timed  # type: ignore[method-assign]
            state = trainer.train()
            row = _row(state.global_step, time.perf_counter() - t0, state.learn_s, cpu0)
    finally:
        trainer_mod.make_vector_env = make_vector_env
    return row, iterations


def phases(iterations: list[dict[str, Any]], wall_s: float, fraction: float) -> dict[str, Row]:
    """Guided and unguided steps/s (iteration time) and a run with ``fraction`` steps guided.

    The time outside iterations (building the model and envs, checkpoints) is spread over the
    run's steps in both phases.
    """
    total_steps = sum(i["steps"] for i in iterations)
    extra_per_step = (wall_s - sum(i["s"] for i in iterations)) / max(total_steps, 1)
    out: dict[str, Row] = {}
    for name, want in (("guided", True), ("unguided", False)):
        its = [i for i in iterations if i["guided"] == want]
        if not its:
            continue
        steps = sum(i["steps"] for i in its)
        s = sum(i["s"] for i in its) + extra_per_step * steps
        out[name] = {
            "sps": steps / s,
            "learn_share": sum(i["learn_s"] for i in its) / s,
            "cpu_ms": 1e3 * sum(i["cpu_s"] for i in its) / steps,  # within iterations
        }
    if "guided" in out and "unguided" in out:
        g, u = out["guided"], out["unguided"]
        per_step = fraction / g["sps"] + (1 - fraction) / u["sps"]
        learn = (
            fraction * g["learn_share"] / g["sps"] + (1 - fraction) * u["learn_share"] / u["sps"]
        )
        cpu = fraction * g["cpu_ms"] + (1 - fraction) * u["cpu_ms"]
        out["weighted"] = {"sps": 1 / per_step, "learn_share": learn / per_step, "cpu_ms": cpu}
    return out


def median_rows(rows: list[Row]) -> Row:
    return {k: statistics.median(r[k] for r in rows) for k in rows[0]}


def fmt(value: float | None, spec: str) -> str:
    return "-" if value is None or value != value else format(value, spec)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenario", default="intersection")
    ap.add_argument("--steps", type=int, default=3200, help="steps of the SB3 and v-ppo runs")
    ap.add_argument("--la-steps", type=int, default=4800, help="steps of the la-ppo run")
    ap.add_argument("--num-envs", type=int, default=2)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--local", type=int, default=1, help="our envs in the main process")
    ap.add_argument("--out", default="bench/results/train-throughput.md")
    a = ap.parse_args()
    torch.set_num_threads(1)
    warnings.filterwarnings("ignore", message=".*mini-batch size")  # SB3: 1600 = 12*128 + 64
    import stable_baselines3  # noqa: F401  (imports are not part of the timed runs)

    import telldrive.rl.trainer  # noqa: F401
    from telldrive.rl import TrainConfig

    fraction = TrainConfig(scenario=a.scenario).teacher_fraction
    runs: dict[str, list[Row]] = {k: [] for k in ("sb3", "sb3s", "v", "la", "g", "u", "w")}
    ratios: dict[str, list[float]] = {k: [] for k in ("sb3s", "v", "la", "g", "u", "w")}
    cpu_ratios: dict[str, list[float]] = {k: [] for k in ratios}
    stock_ratios: dict[str, list[float]] = {k: [] for k in ("sb3", "v", "la", "g", "u", "w")}
    loads: list[float] = []
    order = ["sb3", "sb3s", "v", "la"]
    for r in range(a.rounds):
        this: dict[str, Row] = {}
        for name in order[r % len(order) :] + order[: r % len(order)]:
            loads.append(os.getloadavg()[0])
            if name == "sb3":
                this["sb3"] = run_sb3(a.scenario, a.steps, a.num_envs, a.seed)
            elif name == "sb3s":
                this["sb3s"] = run_sb3(a.scenario, a.steps, a.num_envs, a.seed, stock=True)
            elif name == "v":
                this["v"] = run_ours(a.scenario, "v-ppo", a.steps, a.num_envs, a.seed, a.local)[0]
            else:
                row, its = run_ours(a.scenario, "la-ppo", a.la_steps, a.num_envs, a.seed, a.local)
                this["la"] = row
                ph = phases(its, row["wall_s"], fraction)
                for key, phase in (("g", "guided"), ("u", "unguided"), ("w", "weighted")):
                    if phase in ph:
                        this[key] = ph[phase]
            print(f"round {r + 1} {name}: {this[name]['sps']:.1f} steps/s", flush=True)
        loads.append(os.getloadavg()[0])
        for k, row in this.items():
            runs[k].append(row)
            if k != "sb3":
                ratios[k].append(row["sps"] / this["sb3"]["sps"])
                cpu_ratios[k].append(row["cpu_ms"] / this["sb3"]["cpu_ms"])
            if k != "sb3s":
                stock_ratios[k].append(row["sps"] / this["sb3s"]["sps"])
    names = {
        "sb3": "sb3-ppo",
        "sb3s": "sb3-ppo, stock highway-env simulation",
        "v": "v-ppo (ours)",
        "la": f"la-ppo (ours), whole {a.la_steps}-step run",
        "g": "la-ppo, guided rollout",
        "u": "la-ppo, unguided rollouts",
        "w": f"**la-ppo, {fraction:.0%} guided (weighted)**",
    }
    lines = [
        "| trainer | steps/s | ratio to SB3 | ratio to SB3 on stock | learning share of wall "
        "time | CPU ms/step (main + workers) | CPU/step vs SB3 | wall s |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for k, name in names.items():
        if not runs[k]:
            continue
        m = median_rows(runs[k])
        ratio = 1.0 if k == "sb3" else statistics.median(ratios[k])
        cpu_ratio = 1.0 if k == "sb3" else statistics.median(cpu_ratios[k])
        stock = 1.0 if k == "sb3s" else statistics.median(stock_ratios[k])
        lines.append(
            f"| {name} | {m['sps']:.1f} | {ratio:.2f}x | {stock:.2f}x "
            f"| {fmt(m['learn_share'], '.1%')} "
            f"| {fmt(m['cpu_ms'], '.1f')} | {cpu_ratio:.2f}x | {fmt(m.get('wall_s'), '.0f')} |"
        )
    shown = ("sb3", "sb3s", "v", "g", "u", "w")
    per_round = [
        "| round | 1-min load | "
        + " | ".join(names[k].strip("*").removesuffix(" (ours)") for k in shown)
        + " |",
        "|---" * (len(shown) + 2) + "|",
    ]
    for r in range(a.rounds):
        cells = [
            f"{runs[k][r]['sps']:.1f} ({runs[k][r]['cpu_ms']:.1f})" if r < len(runs[k]) else "-"
            for k in shown
        ]
        per = len(order) + 1  # before each run of the round and at its end
        here = loads[per * r : per * r + per]
        load = f"{min(here):.1f}-{max(here):.1f}"
        per_round.append(f"| {r + 1} | {load} | " + " | ".join(cells) + " |")
    table, rounds_table = "\n".join(lines), "\n".join(per_round)
    print(table)
    HEADER = "\n".join(header())
    text = f"""# Trainer throughput vs Stable-Baselines3 PPO

{HEADER}
Shared with other jobs (1-min load average {min(loads):.1f} to {max(loads):.1f} during the
runs); torch 1 thread

Scenario {a.scenario}, {a.num_envs} envs, rollout 1600, minibatch 128, 10 epochs, lr 5e-4,
clip 0.2 decayed linearly, MLP 128x128 for every trainer; no evaluation during the timed runs.
The same env for every trainer: the default observation, [18, 7] with the ego-state rows, whose
Scene every env step builds (`ego-state-cost.md`).
SB3: `SubprocVecEnv` (fork), one worker per env, on the same env as ours and, as a second peer,
on highway-env's own simulation (`simulation: stock`: the same scenario and observation,
upstream's vehicle and road code at every simulation step). Ours:
`telldrive.rl.vecenv.VectorEnv` with {a.local} env(s) in the main process and one worker per
other env. {a.rounds} rounds of SB3 (both envs) and v-ppo ({a.steps} steps each) and la-ppo
({a.la_steps} steps), interleaved; medians over rounds, the ratio is the median of per-round
ratios. Each run is timed end to end (envs and model built,
trained, envs closed).

la-ppo's teacher labels whole rollouts while the step count is below 10% of the run's steps, so
the first rollout of a short run is guided (the step's Scene kept in the workers, the rule
teacher's advice for the rollout, the distillation and KL terms in the update) and the others are
not (the update still has the distillation and KL terms on the labelled states). The guided and
unguided rows come from the la-ppo run's per-iteration times, and the weighted row is what a real
run, {fraction:.0%} of its steps guided, gets from them.

{table}

Steps/s (CPU ms/step) per round:

{rounds_table}
"""
    Path(a.out).write_text(text)


if __name__ == "__main__":
    main()
