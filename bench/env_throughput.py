"""Environment throughput: stock highway-env, the fast path and the batched simulator (issue 17).

For each scenario, the same env class and config run with ``"simulation"`` set to ``"stock"``
(upstream code), ``"fast"`` (telldrive.driving.fast, per-vehicle objects) and ``"batched"``
(telldrive.driving.batched, structure of arrays), measured side by side in one
run, interleaved in rounds so that machine noise hits all alike:

- single env: policy steps per second of one env;
- a batch of 16 in one process: env steps per second of 16 envs (stock and fast: stepped one
  after the other, ``telldrive.rl.vecenv.VectorEnv(local=16)``; batched: one
  ``BatchedVectorEnv`` of 16);
- 2 processes: two processes, each stepping 8 envs that way (env steps per second, both).

Random actions from a seeded generator, the project's scenario configs with the default
observation (Kinematics rows plus the ego-state rows); ``--no-ego-state`` measures the
Kinematics rows alone. With ``--profile``, the batched simulator's batch-of-16 step is profiled
(cProfile own time by code area); ``--scaling`` times the simulation alone for several batch
sizes (fixed cost per batch step vs work per env).

    .venv/bin/python bench/env_throughput.py --steps 60 --batch-steps 12 --profile \\
        --output bench/results/env-throughput.md
"""

from __future__ import annotations

import argparse
import cProfile
import multiprocessing as mp
import pstats
import sys
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from _report import header  # bench/ (the script's own folder)

from telldrive.driving import batched, make_env

SCENARIOS = ("intersection", "merge", "highway")
MODES = ("stock", "fast", "batched")
BATCH = 16


def _config(mode: str, ego_state: bool) -> dict[str, Any]:
    return {"simulation": mode, "ego_state": ego_state}


def _vector(scenario: str, mode: str, n: int, ego_state: bool) -> Any:
    from telldrive.driving.vector import BatchedVectorEnv
    from telldrive.rl.vecenv import VectorEnv

    fns = [lambda: make_env(scenario, _config(mode, ego_state))] * n
    return BatchedVectorEnv(fns) if mode == "batched" else VectorEnv(fns, local=n)


def run_single(scenario: str, mode: str, steps: int, seed: int, ego_state: bool) -> float:
    """Policy steps per second of one env (episodes reset with the next seed)."""
    env = make_env(scenario, _config(mode, ego_state))
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    env.step(0)  # warm-up
    episode = 0
    start = time.perf_counter()
    for _ in range(steps):
        _, _, terminated, truncated, _ = env.step(int(rng.integers(5)))
        if terminated or truncated:
            episode += 1
            env.reset(seed=seed + 1000 * episode)
    rate = steps / (time.perf_counter() - start)
    env.close()
    return rate


def run_vector(scenario: str, mode: str, n: int, steps: int, seed: int, ego_state: bool) -> float:
    """Env steps per second of ``n`` envs in this process (same-step autoreset)."""
    vec = _vector(scenario, mode, n, ego_state)
    try:
        vec.reset(seed=seed)
        rng = np.random.default_rng(seed)
        vec.step(rng.integers(5, size=n))  # warm-up
        start = time.perf_counter()
        for _ in range(steps):
            vec.step(rng.integers(5, size=n))
        return n * steps / (time.perf_counter() - start)
    finally:
        vec.close()


def _worker(args: tuple[str, str, int, int, int, bool]) -> tuple[float, float, int]:
    scenario, mode, n, steps, seed, ego_state = args
    vec = _vector(scenario, mode, n, ego_state)
    vec.reset(seed=seed)
    rng = np.random.default_rng(seed)
    vec.step(rng.integers(5, size=n))
    start = time.time()
    for _ in range(steps):
        vec.step(rng.integers(5, size=n))
    end = time.time()
    vec.close()
    return start, end, n * steps


def run_processes(
    scenario: str, mode: str, n: int, steps: int, seed: int, ego_state: bool, procs: int = 2
) -> float:
    """Env steps per second of ``procs`` processes of ``n`` envs each, together."""
    ctx = mp.get_context("spawn")
    jobs = [(scenario, mode, n, steps, seed + 100 * k, ego_state) for k in range(procs)]
    with ctx.Pool(procs) as pool:
        results = pool.map(_worker, jobs)
    start = max(r[0] for r in results)  # both running: from the later start to the later end
    end = max(r[1] for r in results)
    return sum(r[2] for r in results) / (end - start)


AREAS = {
    "_decide": "decisions at their times (lane ends, MOBIL, abort rule)",
    "_mobil_all": "decisions at their times (lane ends, MOBIL, abort rule)",
    "_abort": "decisions at their times (lane ends, MOBIL, abort rule)",
    "_neighbours": "neighbour search (front/rear on a lane)",
    "_accelerations": "IDM accelerations",
    "_own_accelerations": "IDM accelerations",
    "_act": "steering controller",
    "_step": "bicycle model and lane update",
    "distances_many": "bicycle model and lane update",
    "_combine": "bicycle model and lane update",
    "_coordinates": "lane coordinates of every vehicle",
    "coordinates_many": "lane coordinates of every vehicle",
    "_collide": "collisions",
    "_maybe_touching": "collisions",
    "_collide_pair": "collisions (upstream's exact test)",
    "handle_collisions": "collisions (upstream's exact test)",
    "_is_colliding": "collisions (upstream's exact test)",
    "are_polygons_intersecting": "collisions (upstream's exact test)",
    "project_polygon": "collisions (upstream's exact test)",
    "polygon": "collisions (upstream's exact test)",
    "__init__": "load the objects into arrays, write them back",
    "store": "load the objects into arrays, write them back",
    "_sync_object": "collisions (upstream's exact test)",
    "_read_object": "collisions (upstream's exact test)",
}


def _area(filename: str, func: str) -> str:
    if "telldrive/driving/batched.py" in filename or "fast/geometry.py" in filename:
        if "fast/geometry.py" in filename and func.startswith("position"):
            return "Scene (ego-state rows)"
        return AREAS.get(func, "simulator, other")
    if "highway_env/utils.py" in filename or "highway_env/vehicle/objects.py" in filename:
        return AREAS.get(func, "upstream, other")
    if "telldrive/driving/scene.py" in filename or "telldrive/driving/risk.py" in filename:
        return "Scene (ego-state rows)"
    if "pydantic" in filename:
        return "Scene (ego-state rows)"
    if "observation" in filename:
        return "Kinematics observation"
    if "highway_env" in filename or "telldrive/driving" in filename:
        return "env step, reward, info (upstream and scenario code)"
    if "numpy" in filename:
        return "numpy Python wrappers"
    return "builtins and C calls (numpy kernels, list ops)"


def profile(scenario: str, steps: int, ego_state: bool) -> tuple[dict[str, float], float, str]:
    vec = _vector(scenario, "batched", BATCH, ego_state)
    vec.reset(seed=5)
    rng = np.random.default_rng(5)
    vec.step(rng.integers(5, size=BATCH))
    prof = cProfile.Profile()
    prof.enable()
    for _ in range(steps):
        vec.step(rng.integers(5, size=BATCH))
    prof.disable()
    vec.close()
    areas: dict[str, float] = defaultdict(float)
    total = 0.0
    raw = pstats.Stats(prof)
    for (filename, _, func), (_, _, tottime, _, _) in raw.stats.items():  # type: ignore[attr-defined]
        areas[_area(filename, func)] += tottime
        total += tottime
    import io

    out = io.StringIO()
    pstats.Stats(prof, stream=out).strip_dirs().sort_stats("tottime").print_stats(12)
    lines = out.getvalue().splitlines()
    head = next(i for i, line in enumerate(lines) if "ncalls" in line)
    return dict(areas), total, "\n".join(lines[head : head + 13])


def scaling(scenario: str, sizes: list[int], steps: int) -> dict[int, float]:
    """Milliseconds of simulation (``batched.simulate``: load, 15 simulation steps, store) per
    env step, for batches of each size (no observation, reward or reset)."""
    out: dict[int, float] = {}
    for n in sizes:
        envs = [make_env(scenario, _config("batched", True)) for _ in range(n)]
        for k, env in enumerate(envs):
            env.reset(seed=300 + k)
        raw = [env.unwrapped for env in envs]
        rng = np.random.default_rng(n)
        batched.simulate(raw, rng.integers(5, size=n).tolist())  # warm-up
        start = time.perf_counter()
        for _ in range(steps):
            batched.simulate(raw, rng.integers(5, size=n).tolist())
        out[n] = 1e3 * (time.perf_counter() - start) / (steps * n)
        for env in envs:
            env.close()
    return out


def measure(args: argparse.Namespace) -> dict[str, Any]:
    res: dict[str, Any] = {"single": defaultdict(list), "batch": defaultdict(list), "procs": {}}
    ego = not args.no_ego_state
    for scenario in args.scenarios:
        modes = list(MODES)
        for r in range(args.rounds):
            for mode in modes:
                res["single"][scenario, mode].append(
                    run_single(scenario, mode, args.steps // args.rounds, r, ego)
                )
                res["batch"][scenario, mode].append(
                    run_vector(scenario, mode, BATCH, args.batch_steps // args.rounds, 10 + r, ego)
                )
        if args.processes:
            for mode in modes:
                res["procs"][scenario, mode] = run_processes(
                    scenario, mode, BATCH // 2, args.batch_steps, 20, ego
                )
        print(
            scenario,
            {m: round(float(np.median(res["single"][scenario, m])), 1) for m in modes},
            {m: round(float(np.median(res["batch"][scenario, m])), 1) for m in modes},
            {m: round(res["procs"].get((scenario, m), 0.0), 1) for m in modes},
            flush=True,
        )
    return res


def _cell(value: float | None, base: float | None) -> str:
    if value is None:
        return "-"
    ratio = f" ({value / base:.1f}x)" if base else ""
    return f"{value:.1f}{ratio}"


def report(args: argparse.Namespace, res: dict[str, Any], profiles: dict[str, Any]) -> str:

    obs = "Kinematics rows only" if args.no_ego_state else "default (Kinematics + ego-state rows)"
    lines = [
        "# Environment throughput: stock highway-env, the fast path, the batched simulator",
        "",
        *(f"- {line}" for line in header()),
        f"- Observation: {obs}. Random actions from seeded generators, the same scenario "
        "config for every variant, which differ only in `simulation`; interleaved rounds "
        f"({args.rounds}), medians. Single: {args.steps} policy steps; batch of {BATCH}: "
        f"{args.batch_steps} vector steps; 2 processes: {BATCH // 2} envs each, "
        f"{args.batch_steps} vector steps each. Ratios are to stock in the same column.",
        "",
        "| scenario | variant | single env (steps/s) | batch of 16, one process (env steps/s) "
        "| 2 processes x 8 (env steps/s) |",
        "|---|---|---:|---:|---:|",
    ]
    for scenario in args.scenarios:
        modes = list(MODES)
        base_s = float(np.median(res["single"][scenario, "stock"]))
        base_p = res["procs"].get((scenario, "stock"))
        for mode in modes:
            s = float(np.median(res["single"][scenario, mode]))
            b = float(np.median(res["batch"][scenario, mode]))
            p = res["procs"].get((scenario, mode))
            lines.append(
                f"| {scenario} | {mode} | {_cell(s, base_s)} | {_cell(b, base_s)} "
                f"| {_cell(p, base_p)} |"
            )
    lines += [
        "",
        "The batch column's ratio is to stock's single-env steps/s (the issue's target: a batch of "
        "16 in one process at 100x a stock env); the 2-process column's ratio is to stock on 2 "
        "processes.",
    ]
    if res.get("scaling"):
        sizes = sorted(next(iter(res["scaling"].values())))
        lines += [
            "",
            "## The floor: fixed cost per batch step vs work per env",
            "",
            "Simulation only (`batched.simulate`: load the objects, 15 simulation steps, write "
            f"back; no observation, reward or reset), ms per env step, {args.scaling_steps} "
            "policy steps per size. With t(N) = fixed / N + per_env (least squares over the "
            "sizes): *fixed* is what a batch step costs whatever its size (numpy's per-call "
            "cost and the Python around it), *per_env* the work that grows with the envs "
            "(array arithmetic, the per-vehicle Python of loading, writing back and the "
            "decisions at their times).",
            "",
            "| scenario | " + " | ".join(f"N={n}" for n in sizes) + " | fixed (ms) "
            "| per env (ms) | fixed share at N=16 |",
            "|---|" + "---:|" * (len(sizes) + 3),
        ]
        for scenario, times in res["scaling"].items():
            x = np.array([1.0 / n for n in sizes])
            y = np.array([times[n] for n in sizes])
            fixed, per_env = np.polyfit(x, y, 1)
            share = (fixed / 16) / (fixed / 16 + per_env)
            lines.append(
                f"| {scenario} | "
                + " | ".join(f"{times[n]:.2f}" for n in sizes)
                + f" | {fixed:.1f} | {per_env:.2f} | {100 * share:.0f}% |"
            )
    if profiles:
        lines += [
            "",
            f"## Where a batched step's time goes (batch of {BATCH}, cProfile own time)",
            "",
        ]
        names = sorted({a for p in profiles.values() for a in p[0]})
        scen = list(profiles)
        lines.append("| area | " + " | ".join(scen) + " |")
        lines.append("|---|" + "---:|" * len(scen))
        for name in names:
            cells = [f"{100 * profiles[s][0].get(name, 0.0) / profiles[s][1]:.0f}%" for s in scen]
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
        lines += ["", "### Top functions by own time", ""]
        for s in scen:
            lines += [f"#### {s}", "", "```", profiles[s][2], "```", ""]
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=int, default=60, help="single-env policy steps")
    parser.add_argument("--batch-steps", type=int, default=12, help="vector steps per batch run")
    parser.add_argument("--rounds", type=int, default=2, help="interleaved rounds")
    parser.add_argument("--no-processes", dest="processes", action="store_false")
    parser.add_argument("--no-ego-state", action="store_true", help="Kinematics rows only")
    parser.add_argument("--profile", action="store_true", help="profile the batched step")
    parser.add_argument("--profile-steps", type=int, default=10)
    parser.add_argument(
        "--scaling", default="1,4,16,64", help="batch sizes of the simulation-only timing"
    )
    parser.add_argument("--scaling-steps", type=int, default=4)
    parser.add_argument("--scenarios", nargs="+", default=list(SCENARIOS), choices=SCENARIOS)
    parser.add_argument("--output", type=Path, default=None, help="write the markdown report")
    args = parser.parse_args()
    res = measure(args)
    profiles: dict[str, Any] = {}
    if args.profile:
        for scenario in args.scenarios:
            profiles[scenario] = profile(scenario, args.profile_steps, not args.no_ego_state)
    res["scaling"] = {}
    if args.scaling:
        sizes = [int(x) for x in args.scaling.split(",")]
        for scenario in args.scenarios:
            res["scaling"][scenario] = scaling(scenario, sizes, args.scaling_steps)
            print(scenario, res["scaling"][scenario], flush=True)
    text = report(args, res, profiles)
    if args.output:
        args.output.parent.mkdir(parents=True, exist_ok=True)
        args.output.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
