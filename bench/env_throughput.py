"""Environment throughput: stock highway-env vs telldrive's fast simulation (issue 3).

For each scenario, the same env class and config run with ``"simulation": "stock"`` (upstream
Road/RoadNetwork/vehicle/observation code) and ``"fast"`` (telldrive.driving.fast, the default),
measured side by side in one run, interleaved in rounds so that machine noise hits both alike:

- single process: policy steps per second of one env, random actions from a seeded generator;
- async: gymnasium's AsyncVectorEnv over 2 worker processes (env steps per second, both envs).

With ``--profile``, cProfile excerpts (top functions by own time) of both variants and the
breakdown of the fast variant's step time by code area are added to the report.

    .venv/bin/python bench/env_throughput.py --steps 200 --async-steps 100 --profile \\
        --output bench/results/env-throughput.md
"""

from __future__ import annotations

import argparse
import cProfile
import datetime as dt
import functools
import io
import os
import platform
import pstats
import sys
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from telldrive.driving import make_env

SCENARIOS = ("intersection", "merge", "highway")
MODES = ("stock", "fast")


def _make(scenario: str, mode: str) -> gym.Env:
    # The simulation alone: the ego-state rows (on by default) are the same telldrive code on
    # both sides and would only dilute the ratio; bench/ego_state_cost.py measures them.
    return make_env(scenario, {"simulation": mode, "ego_state": False})


def run_single(env: gym.Env, steps: int, seed: int) -> float:
    """Policy steps per second over ``steps`` steps (episodes reset with the next seed)."""
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    n_actions = int(env.action_space.n)  # type: ignore[attr-defined]
    episode = 0
    start = time.perf_counter()
    for _ in range(steps):
        _, _, terminated, truncated, _ = env.step(int(rng.integers(n_actions)))
        if terminated or truncated:
            episode += 1
            env.reset(seed=seed + 1000 * episode)
    return steps / (time.perf_counter() - start)


def run_async(scenario: str, mode: str, steps: int, seed: int, workers: int = 2) -> float:
    """Env steps per second (all workers together) of an AsyncVectorEnv."""
    fns = [functools.partial(_make, scenario, mode) for _ in range(workers)]
    venv = gym.vector.AsyncVectorEnv(fns)
    try:
        venv.reset(seed=[seed + i for i in range(workers)])
        rng = np.random.default_rng(seed)
        n_actions = int(venv.single_action_space.n)  # type: ignore[attr-defined]
        venv.step(rng.integers(n_actions, size=workers))  # warm-up
        start = time.perf_counter()
        for _ in range(steps):
            venv.step(rng.integers(n_actions, size=workers))
        return steps * workers / (time.perf_counter() - start)
    finally:
        venv.close()


def measure(scenarios: list[str], steps: int, async_steps: int, rounds: int) -> dict[str, Any]:
    single: dict[tuple[str, str], list[float]] = defaultdict(list)
    vector: dict[tuple[str, str], list[float]] = defaultdict(list)
    for scenario in scenarios:
        envs = {mode: _make(scenario, mode) for mode in MODES}
        for mode in MODES:  # warm-up (imports, caches)
            run_single(envs[mode], 3, seed=99)
        for r in range(rounds):
            for mode in MODES:
                single[scenario, mode].append(run_single(envs[mode], steps // rounds, seed=r))
        for env in envs.values():
            env.close()
        if async_steps:
            async_rounds = min(rounds, 2)
            for r in range(async_rounds):
                for mode in MODES:
                    vector[scenario, mode].append(
                        run_async(scenario, mode, async_steps // async_rounds, seed=7 + r)
                    )
        print(
            scenario,
            {m: round(float(np.median(single[scenario, m])), 1) for m in MODES},
            {m: round(float(np.median(vector[scenario, m])), 1) for m in MODES if vector},
            flush=True,
        )
    return {"single": single, "async": vector}


AREAS = (
    ("telldrive/driving/fast/vehicles.py", "vehicle models (IDM/MOBIL, steering, kinematics)"),
    ("highway_env/vehicle/", "vehicle models (IDM/MOBIL, steering, kinematics)"),
    ("telldrive/driving/fast/observation.py", "observation"),
    ("highway_env/envs/common/observation.py", "observation"),
    ("highway_env/road/lane.py", "lane geometry (per-point upstream calls)"),
    ("telldrive/driving/fast/", "fast road queries (closest lane, neighbours, collisions)"),
    ("highway_env/road/", "upstream road code"),
    ("highway_env/utils.py", "upstream utils (polygons, wrap_to_pi)"),
    ("highway_env/envs/", "env step, observation, reward"),
    ("telldrive/", "scenario code (rewards, info)"),
    ("pandas", "pandas"),
    ("numpy", "numpy Python wrappers"),
)


def _area(filename: str) -> str:
    for prefix, name in AREAS:
        if prefix in filename:
            return name
    return "other (builtins, C calls)"


def profile(scenario: str, mode: str, steps: int) -> tuple[str, dict[str, float], float]:
    env = _make(scenario, mode)
    run_single(env, 3, seed=99)
    prof = cProfile.Profile()
    prof.enable()
    run_single(env, steps, seed=0)
    prof.disable()
    env.close()
    out = io.StringIO()
    stats = pstats.Stats(prof, stream=out)
    stats.strip_dirs().sort_stats("tottime").print_stats(12)
    text = out.getvalue()
    lines = text.splitlines()
    head = next(i for i, line in enumerate(lines) if "ncalls" in line)
    excerpt = "\n".join([lines[head - 3].strip(), *lines[head : head + 13]])
    areas: dict[str, float] = defaultdict(float)
    raw = pstats.Stats(prof)
    total = 0.0
    for (filename, _, _), (_, _, tottime, _, _) in raw.stats.items():  # type: ignore[attr-defined]
        areas[_area(filename)] += tottime
        total += tottime
    return excerpt, dict(areas), total


def report(args: argparse.Namespace, results: dict[str, Any], profiles: dict[str, Any]) -> str:
    single, vector = results["single"], results["async"]
    cpu = platform.processor() or platform.machine()
    lines = [
        "# Environment throughput: stock highway-env vs telldrive.driving.fast",
        "",
        f"- Date: {dt.datetime.now(dt.UTC).strftime('%Y-%m-%d %H:%M UTC')}",
        f"- Machine: {os.cpu_count()} cores ({cpu}), Python {platform.python_version()}, "
        f"numpy {np.__version__}, highway-env 1.12.1 (shared machine: numbers are noisy)",
        f"- Command: `{' '.join(['.venv/bin/python', *sys.argv])}`",
        f"- Single process: {args.steps} policy steps per scenario and variant, in "
        f"{args.rounds} interleaved rounds (median of the rounds); async: "
        f"AsyncVectorEnv, 2 workers, {args.async_steps} vector steps in "
        f"{min(args.rounds, 2)} interleaved rounds (env steps/s, both "
        "workers together). Random actions from a seeded generator; the same scenario config "
        "(project defaults, without the ego-state rows) for both variants, which differ only in "
        "`simulation`.",
        "",
        "| scenario | stock steps/s | fast steps/s | speedup | stock async (2 workers) "
        "| fast async (2 workers) | async speedup |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for scenario in args.scenarios:
        s = float(np.median(single[scenario, "stock"]))
        f = float(np.median(single[scenario, "fast"]))
        row = f"| {scenario} | {s:.1f} | {f:.1f} | **{f / s:.2f}x** |"
        if vector:
            sa = float(np.median(vector[scenario, "stock"]))
            fa = float(np.median(vector[scenario, "fast"]))
            row += f" {sa:.1f} | {fa:.1f} | {fa / sa:.2f}x |"
        else:
            row += " - | - | - |"
        lines.append(row)
    if profiles:
        lines += ["", "## Where a fast step's time goes now (cProfile own time, by code area)", ""]
        names = sorted({a for p in profiles.values() for a in p[1]})
        lines.append("| area | " + " | ".join(args.scenarios) + " |")
        lines.append("|---|" + "---:|" * len(args.scenarios))
        for name in names:
            cells = []
            for scenario in args.scenarios:
                _, areas, total = profiles[scenario, "fast"]
                cells.append(f"{100 * areas.get(name, 0.0) / total:.0f}%")
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
        vm = "vehicle models (IDM/MOBIL, steering, kinematics)"
        rq = "fast road queries (closest lane, neighbours, collisions)"
        share = {
            sc: {
                key: 100 * profiles[sc, "fast"][1].get(key, 0.0) / profiles[sc, "fast"][2]
                for key in (vm, rq, "numpy Python wrappers", "other (builtins, C calls)")
            }
            for sc in args.scenarios
        }
        lines += [
            "",
            "## The floor, and where the next factor would come from",
            "",
            "What is left is per-vehicle Python: the IDM/MOBIL decision, the steering "
            "controller and the kinematic update of each vehicle at each of the 15 simulation "
            "steps per policy step, now "
            + ", ".join(f"{sc} {share[sc][vm]:.0f}%" for sc in args.scenarios)
            + " of a step (own time in the vehicle model code; most of the 'numpy Python "
            "wrappers' and 'builtins' rows are its scalar numpy calls too). The vectorized road "
            "queries are "
            + ", ".join(f"{sc} {share[sc][rq]:.0f}%" for sc in args.scenarios)
            + ", mostly numpy's fixed per-call cost on arrays of 10-20 rows.",
            "",
            "The next factor would come from stepping all vehicles as arrays (structure of "
            "arrays: one vectorized IDM, steering and bicycle-model update for every vehicle "
            "per simulation step, MOBIL only at its 1 s decision times), which removes the "
            "per-vehicle Python and the per-call numpy overhead together. It can stay "
            "bit-identical: numpy's array and scalar paths of sin/cos/tan/arctan/arcsin/"
            "arctan2 agree bit for bit here, and `np.vecdot` reproduces `np.dot`; the work is "
            "in the branches (crashed vehicles, lane changes, route following, yielding). "
            "That needs overriding `Road.act`/`Road.step` wholesale rather than per-vehicle "
            "hot paths. Beyond that, a compiled kernel (numba/C) would be needed.",
        ]
        lines += ["", "## Profiles (top functions by own time)", ""]
        for scenario in args.scenarios:
            for mode, label in (("stock", "before (stock)"), ("fast", "after (fast)")):
                excerpt = profiles[scenario, mode][0]
                lines += [f"### {scenario}, {label}", "", "```", excerpt, "```", ""]
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=int, default=200, help="single-process policy steps")
    parser.add_argument("--rounds", type=int, default=2, help="interleaved rounds")
    parser.add_argument("--async-steps", type=int, default=100, help="0: skip AsyncVectorEnv")
    parser.add_argument("--profile", action="store_true", help="add cProfile excerpts")
    parser.add_argument("--profile-steps", type=int, default=40)
    parser.add_argument("--scenarios", nargs="+", default=list(SCENARIOS), choices=SCENARIOS)
    parser.add_argument("--output", type=Path, default=None, help="write the markdown report")
    args = parser.parse_args()
    results = measure(args.scenarios, args.steps, args.async_steps, args.rounds)
    profiles: dict[tuple[str, str], Any] = {}
    if args.profile:
        for scenario in args.scenarios:
            for mode in MODES:
                profiles[scenario, mode] = profile(scenario, mode, args.profile_steps)
    text = report(args, results, profiles)
    if args.output:
        args.output.parent.mkdir(parents=True, exist_ok=True)
        args.output.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
