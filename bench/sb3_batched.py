"""The SB3 baselines of `telldrive experiment` on the batched simulator, against how they ran
before (SB3's DummyVecEnv over one ``simulation: "fast"`` env, evaluations one episode at a
time), in one run.

    python bench/sb3_batched.py --steps 2000 --episodes 40 --out bench/results/sb3-batched.md

For each scenario and method (dqn, a2c, recurrent-ppo, the experiment's default
hyperparameters, seed 0):

- training: ``model.learn(steps)`` on the old vec env and on ``sb3_vec_env`` with one env (the
  same transitions: the script checks that both runs end with the same parameters), then with
  16 envs in one batch (other hyperparameters in effect: DQN's gradient steps per vec step,
  A2C's and RecurrentPPO's rollouts, so other numbers; its speed only);
- evaluation: a curve point (``curve_episodes`` episodes) and a final test (``--episodes``) of
  the trained model, one by one and as one batch (the same outcomes, checked).

From these it projects one cell of ``experiments/paper.yaml`` (1e5 steps, a curve point every
500 steps, 100 test and 100 held-out episodes), old and new. The order alternates between the
variants so that a machine getting busier does not favour one side.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

from _report import header  # bench/ (the script's own folder)

from telldrive.experiments import parse_config
from telldrive.experiments.config import cell_spec
from telldrive.experiments.methods import MAX_BATCH, Stop, _sb3_model, evaluate, sb3_chooser

METHODS = ("dqn", "a2c", "recurrent-ppo")


def old_vec_env(spec: dict[str, Any]) -> Any:
    """How an SB3 cell's vec env was made before 14edbba (one env, as paper.yaml trains them)."""
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import DummyVecEnv

    from telldrive.driving import make_env

    scenario, env_config = spec["scenario"], spec["env_config"]
    return make_vec_env(
        lambda: make_env(scenario, env_config), n_envs=1, seed=spec["seed"], vec_env_cls=DummyVecEnv
    )


def new_vec_env(spec: dict[str, Any], n: int) -> Any:
    from telldrive.experiments.sb3_envs import sb3_vec_env

    return sb3_vec_env(spec["scenario"], spec["env_config"], n, spec["seed"])


def spec_for(method: str, scenario: str, n: int) -> dict[str, Any]:
    cfg = parse_config(
        {
            "name": "b",
            "methods": [method],
            "scenarios": [scenario],
            "seeds": [0],
            "steps": 100000,
            "num_envs": n,
        }
    )
    return cell_spec(cfg, method, scenario, 0)  # type: ignore[arg-type]


def train(spec: dict[str, Any], venv: Any, steps: int) -> tuple[float, Any]:
    import torch

    torch.set_num_threads(1)
    model = _sb3_model(spec, venv)
    t0 = time.perf_counter()
    model.learn(steps)
    seconds = time.perf_counter() - t0
    venv.close()
    return seconds, model


def same_parameters(a: Any, b: Any) -> bool:
    import torch

    pa, pb = a.policy.state_dict(), b.policy.state_dict()
    return pa.keys() == pb.keys() and all(torch.equal(pa[k], pb[k]) for k in pa)


def timed_eval(
    spec: dict[str, Any], model: Any, method: str, episodes: int, batch: Any, curve: bool
) -> Any:
    choose = sb3_chooser(model, method == "recurrent-ppo")
    t0 = time.perf_counter()
    out = evaluate(spec, choose, episodes, Stop(), method, curve=curve, batch=batch)
    return time.perf_counter() - t0, out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--episodes", type=int, default=40, help="final-test episodes timed")
    ap.add_argument("--scenarios", default="intersection,merge,highway")
    ap.add_argument("--methods", default=",".join(METHODS))
    ap.add_argument("--out", type=Path, default=Path("bench/results/sb3-batched.md"))
    args = ap.parse_args()
    rows: list[str] = []
    totals = {"old": 0.0, "new": 0.0}
    for scenario in args.scenarios.split(","):
        for k, method in enumerate(args.methods.split(",")):
            spec = spec_for(method, scenario, 1)
            spec16 = spec_for(method, scenario, 16)
            order = ["old", "new"] if k % 2 == 0 else ["new", "old"]
            secs: dict[str, float] = {}
            models: dict[str, Any] = {}
            for side in order:
                venv = old_vec_env(spec) if side == "old" else new_vec_env(spec, 1)
                secs[side], models[side] = train(spec, venv, args.steps)
            same = same_parameters(models["old"], models["new"])
            s16, m16 = train(spec16, new_vec_env(spec16, 16), args.steps)
            sps16 = m16.num_timesteps / s16
            model = models["new"]
            curve_n = int(spec["eval"]["curve_episodes"])
            ev: dict[str, float] = {}
            outs: dict[str, Any] = {}
            for side in order:
                batch = None if side == "old" else MAX_BATCH
                c_s, c = timed_eval(spec, model, method, curve_n, batch, True)
                f_s, f = timed_eval(spec, model, method, args.episodes, batch, False)
                ev[f"{side}_curve"], ev[f"{side}_final"] = c_s, f_s
                outs[side] = (c["success_rate"], f["outcomes"], f["mean_return"])
            if outs["old"] != outs["new"]:
                print(f"{scenario} {method}: batched evaluation differs", file=sys.stderr)
                return 1
            sps = {side: models[side].num_timesteps / secs[side] for side in secs}
            cell: dict[str, float] = {}
            for side in ("old", "new"):
                cell[side] = (
                    1e5 / sps[side]
                    + 200 * ev[f"{side}_curve"]
                    + 200 * ev[f"{side}_final"] / args.episodes
                )
                totals[side] += cell[side]
            rows.append(
                f"| {scenario} | {method} | {sps['old']:.0f} | {sps['new']:.0f} "
                f"({sps['new'] / sps['old']:.2f}x) | {'yes' if same else 'NO'} | "
                f"{sps16:.0f} ({sps16 / sps['old']:.2f}x) | "
                f"{ev['old_curve']:.2f} / {ev['new_curve']:.2f} | "
                f"{1000 * ev['old_final'] / args.episodes:.0f} / "
                f"{1000 * ev['new_final'] / args.episodes:.0f} | "
                f"{cell['old'] / 60:.1f} / {cell['new'] / 60:.1f} "
                f"({cell['old'] / cell['new']:.2f}x) |"
            )
            print(rows[-1], file=sys.stderr, flush=True)
    lines = [
        "# The SB3 baselines on the batched simulator",
        "",
        *header("  "),
        "",
        f"Seed 0, the experiment's default hyperparameters; training {args.steps} steps per "
        "variant (on-policy methods finish their rollout: steps/s counts the steps done, "
        "updates included); evaluations of the model trained on one batched env: a curve point "
        f"({spec_for('dqn', 'merge', 1)['eval']['curve_episodes']} episodes) and "
        f"{args.episodes} test episodes, one by one (old) and as one batch (new), the same "
        "outcomes (checked). *Old*: SB3's DummyVecEnv over one `simulation: fast` env and "
        "evaluations one by one (before this change); *new*: `sb3_vec_env` "
        "(`BatchedDummyVecEnv`) and batched evaluations. *Same parameters*: the old and new "
        "training runs end with bit-identical networks. The 16-env column changes the "
        "algorithms' rollouts and gradient steps per vec step (its speed only). The projected "
        "cell is 1e5 training steps at the measured speed, 200 curve points and 200 test "
        "episodes (100 default, 100 held-out traffic) at the measured cost.",
        "",
        "| scenario | method | old steps/s | new steps/s (1 env) | same parameters | new, 16 envs "
        "steps/s | curve point s (old / new) | ms per test episode (old / new) | projected "
        "cell min (old / new) |",
        "|---|---|---:|---:|---|---:|---:|---:|---:|",
        *rows,
        "",
        f"Projected SB3 cells, these {len(rows)} (one seed each): "
        f"{totals['old'] / 3600:.1f} h old, {totals['new'] / 3600:.1f} h new "
        f"({totals['old'] / totals['new']:.2f}x); "
        f"the grid has 3 seeds of each: {3 * totals['old'] / 3600:.1f} h old, "
        f"{3 * totals['new'] / 3600:.1f} h new, one cell at a time.",
        "",
    ]
    args.out.write_text("\n".join(lines))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
