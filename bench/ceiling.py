"""How many test episodes can be driven at all: a perfect-foresight search per episode.

    python bench/ceiling.py --scenario intersection --seeds 999 --episodes 100 \
        --compare runs/base-s0,runs/base-s1 --out bench/results/ceiling-intersection.md

The simulation is deterministic for a seed and a sequence of actions (the same episode every
time), so a copy of the env at a decision foretells exactly what each action leads to. For each
episode the search (``telldrive.teachers.hindsight.search``) looks for one sequence of actions
that arrives without a crash before the time limit: depth first, trying ``speed_up`` first,
then ``cruise``, then ``slow_down`` (the lane changes, where they exist, are left out), with a
growing number of decisions that differ from ``speed_up`` (limited-discrepancy search), and at
most ``--nodes`` simulated decisions.

The share of episodes it solves is a lower bound on what any policy can reach on those seeds
(the best possible success rate, the ceiling): a policy that sees the same observation cannot
do better than one that sees the future. Unsolved episodes are either impossible or beyond the
node budget; the report counts both.

With ``--compare RUN,...`` it reads the per-episode outcomes that ``bench/checkpoints.py`` kept
(``RUN/test-last-SEED-N.json``) and the rule teacher's outcomes on the same seeds (computed
here), and says how many of each policy's failures were avoidable.
"""

from __future__ import annotations

import argparse
import copy
import json
import sys
import time
from pathlib import Path
from typing import Any

from _report import header  # bench/ (the script's own folder)

from telldrive.driving import make_env
from telldrive.driving.actions import action_names
from telldrive.driving.vehicles import PROFILES, ProfiledIDMVehicle
from telldrive.evaluation import make_chooser, run_episodes
from telldrive.teachers.hindsight import Budget, search
from telldrive.teachers.loop import wilson


def scene_model(env: Any) -> None:
    """Reduce a copy of the road to what a Scene carries of it (``telldrive.driving.scene``):
    each other driver's position, lane, speed, heading, route (its destination) and driver
    profile stay; what the Scene does not show is replaced by what a teacher could assume.
    The desired speed becomes its profile's mean (the traffic config's mean speed times the
    profile's factor; an abnormal driver, whose profile the Scene does not name: the standard
    profile at its current speed, at least 1 m/s), the IDM exponent its mean (4), and a
    yielding driver is no longer marked as one (the copy's road rules mark it again at their
    next check if the conflict persists)."""
    traffic = getattr(env.road, "traffic", None)
    for v in env.road.vehicles:
        if v is env.vehicle or not isinstance(v, ProfiledIDMVehicle):
            continue
        if getattr(v, "abnormal", False) or traffic is None:
            p = PROFILES["standard"]
            v.TIME_WANTED, v.COMFORT_ACC_MAX = p.time_wanted, p.comfort_acc_max
            v.COMFORT_ACC_MIN, v.POLITENESS = p.comfort_acc_min, p.politeness
            v.target_speed = max(float(v.speed), 1.0)
        else:
            v.target_speed = max(traffic.mean_speed * PROFILES[v.profile].speed_factor, 1.0)
        v.DELTA = 4.0
        if getattr(v, "is_yielding", False):
            v.is_yielding = False
            v.__dict__.pop("color", None)


def lookahead(
    scenario: str,
    seed: int,
    nodes: int,
    max_slack: int,
    horizon: int,
    config: dict[str, Any],
    model_of: str = "exact",
) -> dict[str, Any]:
    """Drive the episode deciding by a search over the next ``horizon`` decisions on a copy of
    the present only: the copy spawns no new vehicles (the future traffic stays unknown); the
    vehicles on the road keep their routes and driver models (``model_of="exact"``), or only
    what a Scene carries of them (``"scene"``: ``scene_model``)."""
    env = make_env(scenario, config)
    env.reset(seed=seed)
    names = action_names(env)
    fallback = names.index("slow_down")
    used = 0
    info: dict[str, Any] = {}
    done = False
    while not done:
        model = copy.deepcopy(env.unwrapped)
        model.config["spawn_probability"] = 0.0
        if model_of == "scene":
            scene_model(model)
        budget = Budget(nodes)
        plan = search(model, budget, max_slack, horizon=horizon)
        used += budget.used
        _, _, terminated, truncated, info = env.step(plan[0] if plan else fallback)
        done = terminated or truncated
    env.close()
    return {
        "seed": seed,
        "success": bool(info.get("success")),
        "crashed": bool(info.get("crashed")),
        "nodes": used,
    }


def ceiling(
    scenario: str, seed: int, nodes: int, max_slack: int, config: dict[str, Any]
) -> dict[str, Any]:
    env = make_env(scenario, config)
    env.reset(seed=seed)
    names = action_names(env)
    budget = Budget(nodes)
    plan = search(env.unwrapped, budget, max_slack)
    env.close()
    return {
        "seed": seed,
        "solved": plan is not None,
        "exhausted": plan is None and budget.left,  # no plan with <= max_slack
        "nodes": budget.used,
        "plan": None if plan is None else [names[a] for a in plan],
    }


def write(lines: list[str], out: Path | None) -> int:
    """Print the report, and write it to ``out`` unless that would overwrite a file."""
    text = "\n".join(lines) + "\n"
    if out:
        if out.exists():
            raise SystemExit(f"--out {out}: exists; choose another path")
        out.write_text(text)
    print(text)
    return 0


def cached(log: Path | None) -> list[dict[str, Any]]:
    """The episodes a previous invocation with the same ``--log`` finished, in order."""
    if log is None or not log.exists():
        return []
    return [json.loads(line) for line in log.read_text().splitlines() if line.startswith("{")]


def keep(log: Path | None, result: dict[str, Any]) -> None:
    print(json.dumps(result), file=sys.stderr)
    if log is not None:
        with log.open("a") as f:
            f.write(json.dumps(result) + "\n")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--scenario", default="intersection")
    ap.add_argument("--seeds", type=int, default=999, help="episode k uses seed SEEDS + k")
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--nodes", type=int, default=4000, help="simulated decisions per episode")
    ap.add_argument("--max-slack", type=int, default=8, help="decisions other than speed_up")
    ap.add_argument("--env-config", default="{}", help="JSON env overrides")
    ap.add_argument("--compare", default="", help="RUN,... with test-last-SEEDS-EPISODES.json")
    ap.add_argument(
        "--horizon",
        type=int,
        default=0,
        help="> 0: instead of the ceiling, drive each episode by a search over this many next "
        "decisions on a copy of the present without new vehicles (a model-predictive driver)",
    )
    ap.add_argument(
        "--model",
        choices=("exact", "scene"),
        default="exact",
        help="with --horizon: the copy's other drivers as they are (exact), or reduced to what "
        "a Scene carries of them (scene: their desired speed and IDM exponent assumed)",
    )
    ap.add_argument(
        "--log",
        type=Path,
        default=None,
        help="JSON lines, one per episode: appended as episodes finish, and a later invocation "
        "with the same arguments goes on from where it stopped",
    )
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    if args.episodes < 1 or args.nodes < 1 or args.max_slack < 0:
        ap.error("--episodes and --nodes must be >= 1, --max-slack >= 0")
    config = json.loads(args.env_config)
    t0 = time.perf_counter()
    if args.horizon > 0:
        return drive(args, config, t0, argv)
    found = cached(args.log)
    for k in range(len(found), args.episodes):
        found.append(ceiling(args.scenario, args.seeds + k, args.nodes, args.max_slack, config))
        keep(args.log, found[-1])
    wall = time.perf_counter() - t0
    solved = {r["seed"] for r in found if r["solved"]}
    n = len(found)
    exhausted = sum(r["exhausted"] for r in found)
    lo, hi = wilson(len(solved), n)
    lines = [f"# Perfect-foresight ceiling: {args.scenario}, seeds {args.seeds}+k", ""]
    lines += header("  ")
    lines += [
        "",
        f"Episodes: {n} (seeds {args.seeds}..{args.seeds + n - 1}), env overrides "
        f"`{json.dumps(config)}`; search: at most {args.nodes} simulated decisions and "
        f"{args.max_slack} decisions other than speed_up per episode; wall time {wall:.0f} s.",
        "",
        f"- **Solvable: {len(solved)} of {n}, {len(solved) / n:.1%} [{lo:.1%}, {hi:.1%}]** "
        "(a lower bound on the best success rate any policy can reach on these episodes).",
        f"- Unsolved with the search complete ({exhausted}): no sequence with at most "
        f"{args.max_slack} decisions other than speed_up arrives without a crash.",
        f"- Unsolved within the node budget: {n - len(solved) - exhausted}.",
        "",
    ]
    rows: list[tuple[str, dict[int, bool], dict[int, bool]]] = []
    if args.compare:
        chooser, extra = make_chooser("rule", 0)
        res = list(run_episodes(args.scenario, chooser, n, args.seeds, {**config, **extra}))
        rows.append(
            (
                "rule teacher",
                {args.seeds + k: r.success for k, r in enumerate(res)},
                {args.seeds + k: r.crashed for k, r in enumerate(res)},
            )
        )
        for run in args.compare.split(","):
            path = Path(run) / f"test-last-{args.seeds}-{n}.json"
            outs = json.loads(path.read_text())
            rows.append(
                (
                    f"`{run}` last",
                    {o["seed"]: o["success"] for o in outs},
                    {o["seed"]: o["crashed"] for o in outs},
                )
            )
        lines += [
            "| policy | success | failures | avoidable (the search solved them) | crashes "
            "avoidable | timeouts avoidable |",
            "|---|---|---|---|---|---|",
        ]
        for name, success, crashed in rows:
            fails = [s for s, ok in success.items() if not ok]
            avoid = [s for s in fails if s in solved]
            crash_av = sum(crashed[s] for s in avoid)
            k = sum(success.values())
            klo, khi = wilson(k, n)
            lines.append(
                f"| {name} | {k}/{n}, {k / n:.0%} [{klo:.0%}, {khi:.0%}] | {len(fails)} | "
                f"{len(avoid)} | "
                f"{crash_av} of {sum(crashed[s] for s in fails)} | "
                f"{len(avoid) - crash_av} of {len(fails) - sum(crashed[s] for s in fails)} |"
            )
        lines.append("")
    unsolved = [r["seed"] for r in found if not r["solved"]]
    lines.append(f"Unsolved seeds: {', '.join(map(str, unsolved)) or 'none'}.")
    return write(lines, args.out)


def drive(args: argparse.Namespace, config: dict[str, Any], t0: float, argv: Any) -> int:
    found = cached(args.log)
    for k in range(len(found), args.episodes):
        found.append(
            lookahead(
                args.scenario,
                args.seeds + k,
                args.nodes,
                args.max_slack,
                args.horizon,
                config,
                args.model,
            )
        )
        keep(args.log, found[-1])
    n = len(found)
    ok = sum(r["success"] for r in found)
    crashes = sum(r["crashed"] for r in found)
    lo, hi = wilson(ok, n)
    lines = [f"# Model-predictive driver: {args.scenario}, seeds {args.seeds}+k", ""]
    lines += header("  ")
    lines += [
        "",
        f"Episodes: {n}; each decision searches the next {args.horizon} decisions (at most "
        f"{args.nodes} simulated, {args.max_slack} other than speed_up) on a copy of the present "
        "that spawns no new vehicles"
        + (
            ", its other drivers reduced to what a Scene carries of them (`scene_model`: "
            "desired speeds and IDM exponents assumed, yielding marks cleared)"
            if args.model == "scene"
            else ""
        )
        + f"; wall time {time.perf_counter() - t0:.0f} s.",
        "",
        f"- **Success {ok}/{n}, {ok / n:.1%} [{lo:.1%}, {hi:.1%}]**, crashes {crashes / n:.0%}, "
        f"timeouts {(n - ok - crashes) / n:.0%}.",
        "",
        "Failed seeds: "
        + (", ".join(str(r["seed"]) for r in found if not r["success"]) or "none")
        + ".",
    ]
    return write(lines, args.out)


if __name__ == "__main__":
    sys.exit(main())
