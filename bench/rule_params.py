"""How far the rule teacher's parameters alone can take it: a coordinate search over RuleParams.

    python bench/rule_params.py --scenario intersection --search 200 --eval 400 \
        --log bench/results/rule-params/intersection.jsonl --out bench/results/rule-params.md

The teacher loop (``telldrive.teachers.loop``, ``teacher-loop.md``) changes one parameter at a
time by one step, as its failure analysis proposes, and keeps the change when it does not make
validation worse. This asks the question that bounds it: does any setting of the parameters
reach the target (88% on the intersection)? A coordinate search: from the defaults, each
parameter in turn is set to each value of its grid (the others held), the memory-less rule
teacher drives the ``--search`` episodes (seeds ``--search-seed`` + k) with it, and the best
value is kept when it beats the current setting on those same episodes; ``--passes`` passes.

The setting found is then tested on ``--eval`` episodes that the search never saw (seeds
``--eval-seed`` + k), paired with the defaults on the same episodes. A search picks the best
of many noisy comparisons, so only the held-out test says what it found. Every evaluation is
kept in ``--log`` (JSON lines): an interrupted run goes on from where it stopped.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

from _report import header  # bench/ (the script's own folder)

from telldrive.teachers import loop
from telldrive.teachers.loop import Outcome, paired, wilson
from telldrive.teachers.params import DEFAULT_PARAMS, RuleParams
from telldrive.teachers.rule import RuleTeacher

#: The values each parameter is tried at (within RuleParams' bounds; the defaults included).
GRID: dict[str, list[float]] = {
    "buffer_s": [0.0, 0.1, 0.2, 0.3, 0.5, 0.8],
    "zone_m": [2.0, 3.0, 4.0, 5.0, 6.0],
    "start_acc": [1.0, 1.5, 2.0, 3.0, 4.0],
    "yield_speed": [0.0, 0.5, 1.0, 2.0, 3.0],
    "min_enter_ttcp_s": [0.0, 1.0, 2.0, 3.0],
    "commit_margin_m": [0.0, 0.5, 1.0, 2.0, 4.0],
    "min_gap_m": [1.0, 1.5, 2.5, 3.5],
    "headway_s": [0.0, 0.25, 0.5, 1.0],
    "gap_accept": [0.75, 1.0, 1.5, 2.0],
}
#: Parameters that a scenario's rules read (the others leave its episodes unchanged).
USED = {
    "intersection": [
        "buffer_s",
        "zone_m",
        "start_acc",
        "yield_speed",
        "min_enter_ttcp_s",
        "commit_margin_m",
        "min_gap_m",
        "headway_s",
    ],
    "merge": list(GRID),
    "highway": list(GRID),
}


def drive(
    scenario: str, params: RuleParams, seed: int, episodes: int, env_config: dict[str, Any]
) -> list[Outcome]:
    """The teacher with ``params`` on seeds seed..seed+episodes-1 (``teachers.loop.drive``)."""
    teacher = RuleTeacher(params=params)
    return loop.drive(teacher, scenario, range(seed, seed + episodes), env_config)  # type: ignore[arg-type]


class Log:
    """Evaluations by (scenario, params, seed, episodes), kept in a JSON-lines file."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.done: dict[str, list[Outcome]] = {}
        if path.exists():
            for line in path.read_text().splitlines():
                if line.strip():
                    r = json.loads(line)
                    self.done[r["key"]] = _read(r)

    @staticmethod
    def key(scenario: str, params: RuleParams, seed: int, n: int, env: dict[str, Any]) -> str:
        return json.dumps([scenario, params.model_dump(), seed, n, env], sort_keys=True)

    def get(
        self, scenario: str, params: RuleParams, seed: int, n: int, env: dict[str, Any]
    ) -> list[Outcome]:
        k = self.key(scenario, params, seed, n, env)
        if k not in self.done:
            t0 = time.perf_counter()
            out = drive(scenario, params, seed, n, env)
            self.done[k] = out
            self.path.parent.mkdir(parents=True, exist_ok=True)
            with self.path.open("a") as f:
                record = {
                    "key": k,
                    "wall_s": round(time.perf_counter() - t0, 1),
                    **_compact(out),
                }
                f.write(json.dumps(record) + "\n")
        return self.done[k]


def _compact(outs: list[Outcome]) -> dict[str, Any]:
    """Outcomes as the log keeps them: the first seed, a letter per episode (s success, c
    crash, t timeout) and the steps."""
    letters = "".join("s" if o.success else "c" if o.crashed else "t" for o in outs)
    return {"seed": outs[0].seed, "outcomes": letters, "steps": [o.steps for o in outs]}


def _read(r: dict[str, Any]) -> list[Outcome]:
    if not isinstance(r["outcomes"], str):  # the first format: one object per episode
        return [Outcome(**o) for o in r["outcomes"]]
    return [
        Outcome(seed=r["seed"] + k, success=c == "s", crashed=c == "c", steps=n)
        for k, (c, n) in enumerate(zip(r["outcomes"], r["steps"], strict=True))
    ]


def rate(outs: list[Outcome]) -> float:
    return sum(o.success for o in outs) / len(outs)


def fmt_rate(outs: list[Outcome]) -> str:
    k, n = sum(o.success for o in outs), len(outs)
    lo, hi = wilson(k, n)
    crash = sum(o.crashed for o in outs) / n
    timeout = 1 - k / n - crash
    interval = f"[{100 * lo:.1f}, {100 * hi:.1f}]"
    return f"{100 * k / n:.1f}% {interval}, {100 * crash:.1f}% / {100 * timeout:.1f}%"


def search(args: argparse.Namespace, log: Log, env: dict[str, Any], out: list[str]) -> RuleParams:
    sc, seed, n = args.scenario, args.search_seed, args.search
    best = DEFAULT_PARAMS
    best_outs = log.get(sc, best, seed, n, env)
    out.append(f"Defaults on the search episodes: {fmt_rate(best_outs)}")
    out.append("")
    out.append("| pass | parameter | values tried: success on the search episodes | kept |")
    out.append("|---|---|---|---|")
    for p in range(args.passes):
        changed = False
        for name in USED[sc]:
            tried = []
            for value in GRID[name]:
                cand = best.changed(**{name: value})
                outs = log.get(sc, cand, seed, n, env)
                tried.append((value, outs))
                print(f"pass {p + 1} {name}={value}: {100 * rate(outs):.1f}%", flush=True)
            value, outs = max(tried, key=lambda t: (rate(t[1]), t[0] == getattr(best, name)))
            keep = rate(outs) > rate(best_outs)
            cells = ", ".join(f"{v:g}: {100 * rate(o):.1f}%" for v, o in tried)
            kept = f"{name} = {value:g}" if keep else "-"
            out.append(f"| {p + 1} | {name} (was {getattr(best, name):g}) | {cells} | {kept} |")
            if keep:
                best, best_outs, changed = best.changed(**{name: value}), outs, True
        if not changed:
            break
    out.append("")
    out.append(f"Found on the search episodes: {fmt_rate(best_outs)}")
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="intersection", choices=sorted(USED))
    ap.add_argument("--env-config", default="{}", help="JSON env overrides")
    ap.add_argument("--search", type=int, default=200, help="search episodes")
    ap.add_argument("--search-seed", type=int, default=500_000)
    ap.add_argument("--eval", type=int, default=400, help="held-out test episodes")
    ap.add_argument("--eval-seed", type=int, default=600_000)
    ap.add_argument("--passes", type=int, default=2)
    ap.add_argument("--log", type=Path, required=True)
    ap.add_argument("--out", type=Path)
    args = ap.parse_args()
    env = json.loads(args.env_config)
    if (
        args.search_seed < args.eval_seed + args.eval
        and args.eval_seed < args.search_seed + args.search
    ):
        sys.exit("error: --search-seed episodes overlap --eval-seed episodes")
    t0 = time.perf_counter()
    log = Log(args.log)
    body: list[str] = []
    best = search(args, log, env, body)
    base = log.get(args.scenario, DEFAULT_PARAMS, args.eval_seed, args.eval, env)
    found = log.get(args.scenario, best, args.eval_seed, args.eval, env)
    diff, (lo, hi) = paired(found, base)
    changed = {k: v for k, v in best.model_dump().items() if v != getattr(DEFAULT_PARAMS, k)}
    lines = [
        f"## {args.scenario}, env overrides `{json.dumps(env)}`",
        "",
        *header(),
        "",
        f"Search: {args.search} episodes (seeds {args.search_seed}+k), at most {args.passes} "
        f"passes; held-out test: {args.eval} episodes (seeds {args.eval_seed}+k); wall time of "
        f"this invocation {time.perf_counter() - t0:.0f} s (evaluations in `{args.log}` are "
        "reused). Success [95% Wilson interval], crash / timeout.",
        "",
        f"- **Held-out test: found {fmt_rate(found)}; defaults {fmt_rate(base)}; paired "
        f"{100 * diff:+.1f} [{100 * lo:+.1f}, {100 * hi:+.1f}] points.**",
        f"- Setting found: `{json.dumps(changed) if changed else 'the defaults'}`.",
        "",
        *body,
        "",
    ]
    text = "\n".join(lines)
    print(text)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text)


if __name__ == "__main__":
    main()
