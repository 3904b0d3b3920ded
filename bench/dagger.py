"""Can the student's network drive as its teacher does? DAgger: the student is trained on the
teacher's labels of the states it visits itself, not only of the teacher's own states.

    python bench/dagger.py --teacher predictive --fit-seed 0 --dir runs/dagger \\
        [--iterations 6] [--episodes 40] [--seed S] [--test-seed 10000] \\
        [--test-episodes 100] --log bench/results/dagger/predictive-s0.json

Iteration 0: the teacher drives ``--episodes`` episodes (seeds ``seed + k``) and every state is
labelled with its own decision. Iteration i >= 1: the student of iteration i-1 drives the next
``--episodes`` seeds (greedy), and the teacher labels every state it visited, from the same
Scene (Ross et al. 2011, with beta = 1 at the first iteration and 0 after). After each
iteration a fresh student (the la-ppo network: f_S, f_T, the fusion, pi and pi_hat_T) is fitted
to all the labels gathered so far (cross-entropy on pi and on pi_hat_T) and tested, greedy, on
``--test-episodes`` episodes (seeds ``test-seed + k``, the paper grid's test episodes) of the
default traffic and of the held-out traffic (``HELDOUT_TRAFFIC``). No iteration is chosen on
the test: every one is reported.

Resumable: the labelled states and the log are written to ``--dir`` after every iteration, and
an invocation goes on from them. ``--log`` is the compact result (per-iteration outcomes, in
the experiment cells' format under ``final`` / ``heldout`` for ``bench/pair_cells.py``).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import torch
from _report import command, versions  # bench/ (the script's own folder)

from telldrive.driving import action_names, deep_merge, make_env
from telldrive.evaluation import MAX_BATCH, EpisodeTrace, policy_chooser, run_episodes
from telldrive.experiments.config import HELDOUT_TRAFFIC
from telldrive.rl import losses
from telldrive.rl.networks import StudentPolicy
from telldrive.schemas import Scene

_TEACHER: Any = None


def make_teacher(name: str) -> Any:
    if name == "rule":
        from telldrive.teachers.rule import RuleTeacher

        return RuleTeacher()
    from telldrive.teachers.predictive import PredictiveTeacher

    return PredictiveTeacher(env_config={})  # the episodes' config: the default traffic


def teacher_chooser(teacher: Any, index: dict[str, int]) -> Any:
    """The teacher driving: its action for the step's Scene, as the env's index."""

    def choose(env: Any, scene: Scene, obs: Any) -> int:
        return index[str(teacher.advise_one(scene).action)]

    return choose


def _init_worker(name: str) -> None:
    global _TEACHER
    torch.set_num_threads(1)
    _TEACHER = make_teacher(name)


def _label(scenes: list[Scene]) -> list[str]:
    return [str(_TEACHER.advise_one(s).action) for s in scenes]


def label(teacher: str, scenes: list[Scene], workers: int) -> list[str]:
    """The teacher's action name for each Scene, in ``workers`` processes."""
    if workers <= 1:
        _init_worker(teacher)
        return _label(scenes)
    chunks = [scenes[i::workers] for i in range(workers)]
    with ProcessPoolExecutor(workers, initializer=_init_worker, initargs=(teacher,)) as pool:
        parts = list(pool.map(_label, chunks))
    out: list[str] = [""] * len(scenes)
    for i, part in enumerate(parts):
        out[i::workers] = part
    return out


def fit(obs: np.ndarray, actions: np.ndarray, n_actions: int, seed: int, epochs: int) -> Any:
    """A fresh la-ppo student fitted to the labels: cross-entropy on pi and on pi_hat_T."""
    torch.manual_seed(seed)
    policy = StudentPolicy(obs.shape[1], n_actions, "la-ppo")
    opt = torch.optim.AdamW(policy.parameters(), lr=1e-3, weight_decay=1e-4)
    x, y = torch.as_tensor(obs), torch.as_tensor(actions)
    gen = torch.Generator().manual_seed(seed)
    for _ in range(epochs):
        order = torch.randperm(len(y), generator=gen)
        for start in range(0, len(y), 128):
            idx = order[start : start + 128]
            out = policy(x[idx])
            assert out.teacher_logits is not None
            loss = torch.nn.functional.cross_entropy(out.logits, y[idx])
            loss = loss + losses.distillation_loss(out.teacher_logits, y[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
    return policy.eval()


def test(policy: Any, scenario: str, episodes: int, seed: int, config: dict[str, Any]) -> str:
    got = run_episodes(scenario, policy_chooser(policy), episodes, seed, config, batch=MAX_BATCH)
    return "".join("s" if r.success else "c" if r.crashed else "t" for r in got)


def _rate(letters: str) -> dict[str, Any]:
    from telldrive.teachers.loop import wilson

    n = len(letters)
    k = letters.count("s")
    lo, hi = wilson(k, n)
    return {
        "episodes": n,
        "success_rate": k / n,
        "crash_rate": letters.count("c") / n,
        "timeout_rate": letters.count("t") / n,
        "ci95": [lo, hi],
    }


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--teacher", choices=("rule", "predictive"), required=True)
    ap.add_argument("--scenario", default="intersection")
    ap.add_argument("--iterations", type=int, default=6, help="student-driven iterations")
    ap.add_argument("--episodes", type=int, default=40, help="labelled episodes per iteration")
    ap.add_argument(
        "--seed",
        type=int,
        default=None,
        help="seeds of the labelled episodes (default 940000 + 10000 x --fit-seed)",
    )
    ap.add_argument("--fit-seed", type=int, default=0)
    ap.add_argument("--epochs", type=int, default=40)
    ap.add_argument("--test-seed", type=int, default=10_000)
    ap.add_argument("--test-episodes", type=int, default=100)
    ap.add_argument(
        "--env-config",
        default="{}",
        help="the student's observation as env overrides (JSON), e.g. "
        '\'{"observation": {"vehicles_count": 2}}\'; the traffic stays the default',
    )
    ap.add_argument("--workers", type=int, default=2, help="labelling processes")
    ap.add_argument("--dir", type=Path, required=True, help="labelled states and the log")
    ap.add_argument("--log", type=Path, required=True, help="the compact result (JSON)")
    args = ap.parse_args(argv)
    if args.seed is None:
        args.seed = 940_000 + 10_000 * args.fit_seed
    if args.iterations < 0 or args.episodes < 1 or args.test_episodes < 1:
        ap.error("--iterations must be >= 0, --episodes and --test-episodes >= 1")
    end = args.seed + (args.iterations + 1) * args.episodes
    if args.seed < args.test_seed + args.test_episodes and args.test_seed < end:
        ap.error("--seed: the labelled episodes' seeds must not overlap the test seeds")
    try:
        observed = json.loads(args.env_config)
    except json.JSONDecodeError as e:
        ap.error(f"--env-config: not JSON: {e}")
    if not isinstance(observed, dict) or set(observed) - {"observation", "ego_state"}:
        ap.error("--env-config: only the observation's keys (observation, ego_state)")
    torch.set_num_threads(1)
    tag = "" if not observed else "-" + hashlib.sha256(args.env_config.encode()).hexdigest()[:8]
    run = args.dir / f"{args.teacher}-{args.scenario}-s{args.fit_seed}{tag}"
    run.mkdir(parents=True, exist_ok=True)
    setup = {
        k: getattr(args, k)
        for k in ("teacher", "scenario", "episodes", "seed", "fit_seed", "epochs", "test_seed")
    }
    setup["test_episodes"] = args.test_episodes
    if observed:
        setup["env_config"] = observed
    state_path = run / "state.json"
    data_path = run / "labels.npz"
    if state_path.exists():
        state = json.loads(state_path.read_text())
        if state["setup"] != setup:
            ap.error(f"--dir: {run} holds a run with other settings: {state['setup']}")
        with np.load(data_path, allow_pickle=False) as z:
            obs, actions = z["obs"], z["actions"]
    else:
        state = {"setup": setup, "iterations": []}
        obs = np.zeros((0, 0), np.float32)
        actions = np.zeros(0, np.int64)
    env = make_env(args.scenario, observed)
    names = action_names(env)
    env.close()
    index = {n: i for i, n in enumerate(names)}
    heldout = deep_merge(observed, HELDOUT_TRAFFIC[args.scenario])
    policy: Any = None
    if state["iterations"]:
        policy = fit(obs, actions, len(names), args.fit_seed, args.epochs)
    for it in range(len(state["iterations"]), args.iterations + 1):
        t0 = time.perf_counter()
        traces: list[EpisodeTrace] = []
        seed = args.seed + it * args.episodes
        if it == 0:
            chooser = teacher_chooser(make_teacher(args.teacher), index)
            driven = "teacher"
        else:
            chooser = policy_chooser(policy)
            driven = "student"
        outcomes = run_episodes(
            args.scenario, chooser, args.episodes, seed, observed, traces.append, batch=MAX_BATCH
        )
        drove = "".join("s" if r.success else "c" if r.crashed else "t" for r in outcomes)
        scenes = [s for t in traces for s in t.scenes]
        new_obs = np.stack(
            [np.asarray(o, np.float32).reshape(-1) for t in traces for o in t.observations]
        )
        if it == 0:
            labels = [a for t in traces for a in t.actions]
        else:
            labels = label(args.teacher, scenes, args.workers)
        new_actions = np.asarray([index[str(a)] for a in labels], np.int64)
        agree = None
        if it > 0:
            took = np.asarray([index[str(a)] for t in traces for a in t.actions])
            agree = float((took == new_actions).mean())
        label_s = time.perf_counter() - t0
        obs = new_obs if obs.size == 0 else np.concatenate([obs, new_obs])
        actions = np.concatenate([actions, new_actions])
        policy = fit(obs, actions, len(names), args.fit_seed, args.epochs)
        final = test(policy, args.scenario, args.test_episodes, args.test_seed, observed)
        held = test(policy, args.scenario, args.test_episodes, args.test_seed, heldout)
        record = {
            "iteration": it,
            "driven_by": driven,
            "seeds": [seed, seed + args.episodes - 1],
            "driven": _rate(drove) | {"outcomes": drove},
            "states": int(new_obs.shape[0]),
            "labelled_total": int(actions.size),
            "student_agrees_with_labels": agree,
            "final": _rate(final) | {"seed": args.test_seed, "outcomes": final},
            "heldout": _rate(held) | {"seed": args.test_seed, "outcomes": held},
            "label_s": round(label_s, 1),
            "wall_s": round(time.perf_counter() - t0, 1),
        }
        state["iterations"].append(record)
        np.savez_compressed(data_path, obs=obs, actions=actions)
        state_path.write_text(json.dumps(state, indent=1))
        print(
            f"iteration {it} ({driven} drove {drove.count('s')}/{len(drove)}): "
            f"{record['states']} states, {actions.size} in all; test "
            f"{final.count('s')}/{len(final)}, held out {held.count('s')}/{len(held)}; "
            f"{record['wall_s']:.0f} s",
            flush=True,
        )
    last = state["iterations"][-1]
    result = {
        "command": command(),
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        "versions": versions(),
        "setup": setup,
        "iterations": state["iterations"],
        # the last iteration as an experiment cell (bench/pair_cells.py reads seed*/result.json)
        "seed": args.fit_seed,
        "final": last["final"],
        "heldout": last["heldout"],
    }
    args.log.parent.mkdir(parents=True, exist_ok=True)
    args.log.write_text(json.dumps(result, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
