"""The teacher's closed loop over K reflection rounds, against the same teacher with the loop off.

    python bench/teacher_loop.py --configs intersection,intersection-dense,merge,highway \\
        --rounds 5 --episodes 100 --validation 100 --eval 200

Per config: the rule teacher drives ``--episodes`` sessions per round on reflection seeds,
reflects and updates (``telldrive.teachers.loop``); after each round it is evaluated on
``--eval`` fixed evaluation seeds that are never reflected on or validated on. The ablation is
the same teacher with the loop off (no memory writes, no lessons): it does not change between
rounds, so its evaluation is run once and compared, paired by seed, with every round.

Seeds: reflection 100000 + round * episodes + k, validation 200000 + k, evaluation
``--eval-seed`` (300000) + k. ``--line-steps`` (default 1,2,3): the multiples of a constraint
proposal's step that are validated (``telldrive.teachers.loop.line_search``); 1 is the loop as
it was before 2026-12-22 (one step per proposal).
``--teacher predictive`` puts the predictive teacher (``telldrive.teachers.predictive``) in
the loop, with its own --runs and --out:

    python bench/teacher_loop.py --teacher predictive --configs intersection --hindsight \
        --runs runs/teacher-loop-predictive --out bench/results/teacher-loop-predictive.md

Resumable: each config's loop state and per-round evaluations live in --runs/<config>/; a
finished round is never run again. The report (--out, and its .json) is written from them after
every round; a config whose rounds are not all done is reported as far as it got.

``--keep DIR`` (e.g. bench/results/teacher-loop-predictive) also writes, at the end of every
round, a compact copy of each config's state to DIR/<config>/: the loop's state (parameters,
versioned lessons, validation outcomes), its memory as JSON (``MemoryStore.dump``: every record
with its id, vector, times and hit count) and the per-round evaluations. Commit it, and a loop
goes on on another machine: a config that --runs does not hold is restored from DIR, and one
that --runs holds as it was left mid-round (its memory no longer what DIR's round end recorded)
is moved aside to <config>.interrupted-N and restored, so the round runs again from its start.
Its drives are not driven again: every drive without traces (validations, evaluations) is
appended to DIR/<config>/drives.jsonl (--runs/<config>/loop/ without --keep) with its outcomes
and memory hit counts, keyed by what decides it, and a round run again reads them from there
(``TeacherLoop.drive_log``). Only its reflection sessions are driven again.
"""

from __future__ import annotations

import argparse
import itertools
import json
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

from _report import header  # bench/ (the script's own folder)

from telldrive.teachers.loop import (
    LINE_STEPS,
    LoopConfig,
    Outcome,
    TeacherLoop,
    drive,
    paired,
    wilson,
)
from telldrive.teachers.predictive import PredictiveTeacher
from telldrive.teachers.rule import RuleTeacher

EVAL_SEED = 300_000
#: The configs a run may name: scenario and env overrides.
CONFIGS: dict[str, tuple[str, dict[str, Any]]] = {
    "intersection": ("intersection", {}),
    # Denser than the default (10 initial vehicles, spawn 0.6) with the default driver mix; the
    # paper-table issue's held-out traffic adds abnormal drivers instead.
    "intersection-dense": ("intersection", {"initial_vehicle_count": 14, "spawn_probability": 0.8}),
    "merge": ("merge", {}),
    "highway": ("highway", {}),
}


def rates(outcomes: list[Outcome]) -> dict[str, Any]:
    n = len(outcomes)
    out: dict[str, Any] = {"episodes": n}
    for label in ("success", "crash", "timeout"):
        k = sum(o.label == label for o in outcomes)
        out[label] = k / n
        out[f"{label}_ci95"] = wilson(k, n)
    return out


def loop_off(teacher: str, env_config: dict[str, Any]) -> Any:
    """The teacher with the loop off: its defaults, no memory."""
    return PredictiveTeacher(env_config=env_config) if teacher == "predictive" else RuleTeacher()


KEPT = ("setup.json", "evals.json", "loop_state.json", "memory.json", "fingerprint.txt")


def keep(root: Path, loop: TeacherLoop | None, dest: Path) -> None:
    """Write the compact copy of one config's state (``--keep``) to ``dest``, file by file
    through a temporary name, the fingerprint last: a copy with a fingerprint is whole."""
    dest.mkdir(parents=True, exist_ok=True)
    (dest / "fingerprint.txt").unlink(missing_ok=True)
    files = {"setup.json": (root / "setup.json").read_text()}
    if (root / "evals.json").exists():
        files["evals.json"] = (root / "evals.json").read_text()
    if loop is not None:
        files["loop_state.json"] = loop.state_path.read_text()
        files["memory.json"] = json.dumps(loop.store.dump())
    else:
        for stale in ("loop_state.json", "memory.json"):
            (dest / stale).unlink(missing_ok=True)
    files["fingerprint.txt"] = "" if loop is None else loop.fingerprint()
    for fname, text in files.items():
        tmp = dest / f".{fname}.tmp"
        tmp.write_text(text)
        tmp.replace(dest / fname)


def restore(root: Path, kept: Path, config: LoopConfig, log: Any) -> None:
    """Bring --runs/<config> back from its compact copy ``kept`` when --runs does not hold it,
    or holds it otherwise than at the kept round's end (left mid-round: its loop state or its
    memory differ), moved aside first: nothing is deleted."""
    if not (kept / "fingerprint.txt").exists():
        return  # nothing kept yet, or a copy that was cut off before it was whole
    state = kept / "loop_state.json"
    there = (state.read_text() if state.exists() else None, (kept / "fingerprint.txt").read_text())
    if (root / "setup.json").exists():
        here: tuple[str | None, str] = (None, "")
        if (live := root / "loop" / "loop_state.json").exists():
            loop = TeacherLoop(config, root / "loop")
            try:
                here = (live.read_text(), loop.fingerprint())
            finally:
                loop.close()
        if here == there:
            return  # --runs is where the copy is: go on from it
        n = 1
        while (aside := root.with_name(f"{root.name}.interrupted-{n}")).exists():
            n += 1
        root.rename(aside)
        log(f"{root}: not at the kept round end ({kept}); moved aside to {aside}")
    (root / "loop").mkdir(parents=True, exist_ok=True)
    for fname in ("setup.json", "evals.json"):
        if (kept / fname).exists():
            (root / fname).write_text((kept / fname).read_text())
    if (kept / "loop_state.json").exists():
        from telldrive.memory import MemoryStore, StoreConfig

        store = MemoryStore(
            StoreConfig(
                db_path=str(root / "loop" / "memory.sqlite3"), capacity=config.memory_capacity
            )
        ).open()
        try:
            store.load_dump(json.loads((kept / "memory.json").read_text()))
        finally:
            store.close()
        (root / "loop" / "loop_state.json").write_text((kept / "loop_state.json").read_text())
    log(f"{root}: restored from {kept}")


def run_config(
    name: str, args: argparse.Namespace, log: Any, on_round: Any = None
) -> dict[str, Any]:
    """Run (or resume) one config's rounds; ``on_round(result)`` after each, with the result as
    far as it got."""
    scenario, env_config = CONFIGS[name]
    root = Path(args.runs) / name
    kept = Path(args.keep) / name if args.keep else None
    config = LoopConfig(
        scenario=scenario,  # type: ignore[arg-type]
        env_config=env_config,
        episodes=args.episodes,
        validation_episodes=args.validation,
        validation_stages=tuple(args.validation_stages),
        hindsight=args.hindsight,
        line_steps=tuple(args.line_steps),
        teacher=args.teacher,
        workers=args.workers,
    )
    if kept is not None:
        restore(root, kept, config, log)
    root.mkdir(parents=True, exist_ok=True)
    evals_path = root / "evals.json"
    evals: dict[str, Any] = json.loads(evals_path.read_text()) if evals_path.exists() else {}
    seeds = range(args.eval_seed, args.eval_seed + args.eval)
    setup: dict[str, Any] = {"eval_seed": args.eval_seed, "line_steps": list(args.line_steps)}
    if args.teacher != "rule":  # a rule run's setup as it was before this option
        setup["teacher"] = args.teacher
    if args.validation_stages:  # likewise
        setup["validation_stages"] = list(args.validation_stages)
    setup_path = root / "setup.json"
    # a runs dir from before these options had the fixed evaluation seeds and one step
    legacy = {"eval_seed": EVAL_SEED, "line_steps": [1]} if evals_path.exists() else setup
    before = json.loads(setup_path.read_text()) if setup_path.exists() else legacy
    if before != setup:
        raise SystemExit(
            f"error: {root} was run with {before}, not {setup}; give this run its own --runs"
        )
    setup_path.write_text(json.dumps(setup))

    def save() -> None:
        evals_path.write_text(json.dumps(evals))

    if "off" not in evals:
        t0 = time.time()
        off_teacher = loop_off(args.teacher, env_config)
        evals["off"] = [asdict(o) for o in drive(off_teacher, scenario, seeds, env_config)]
        evals["off_s"] = time.time() - t0
        save()
        if kept is not None and not (root / "loop" / "loop_state.json").exists():
            keep(root, None, kept)
    off = [Outcome(**o) for o in evals["off"]]
    # the drives made so far, beside the kept copy where there is one: a round cut off
    # mid-way, run again (here or on another machine), drives only what it had not driven
    drive_log = (kept if kept is not None else root / "loop") / "drives.jsonl"
    loop = TeacherLoop(config, root / "loop", drive_log=drive_log)

    def result() -> dict[str, Any]:
        done = min(loop.state.rounds_done, args.rounds)
        rounds = []
        for r in range(done + 1):
            outs = off if r == 0 else [Outcome(**o) for o in evals[f"round{r}"]["outcomes"]]
            diff, ci = paired(outs, off)
            row = {"round": r, **rates(outs), "vs_off": diff, "vs_off_ci95": ci}
            if r:
                row["seconds"] = evals[f"round{r}"]["seconds"]
                row["params"] = evals[f"round{r}"]["params"]
                row["reused"] = evals[f"round{r}"].get("reused", False)
            rounds.append(row)
        out = {
            "config": name,
            "scenario": scenario,
            "env_config": env_config,
            "teacher": args.teacher,
            "rounds_planned": args.rounds,
            "off": rates(off),
            "rounds": rounds,
            "lessons": [asdict(x) for x in loop.state.lessons],
            "params": loop.state.params.model_dump(exclude_defaults=True),
            "memory_records": loop.store.table_counts().get(scenario, 0),
            "off_seconds": evals.get("off_s"),
            "seconds": sum(evals[f"round{r}"]["seconds"] for r in range(1, done + 1)),
        }
        (root / "result.json").write_text(json.dumps(out, indent=1))
        return out

    try:
        while loop.state.rounds_done < args.rounds:
            t0 = time.time()
            before = loop.fingerprint()
            summary = loop.run_round(log=lambda s: log(f"{name}: {s}"))
            r = summary["round"]
            previous = evals["off"] if r == 0 else evals[f"round{r}"]["outcomes"]
            reused = loop.fingerprint() == before and loop.config.closed
            # nothing was kept: the same teacher drives the same seeds alike
            outcomes = [Outcome(**o) for o in previous] if reused else loop.drive(seeds)
            evals[f"round{r + 1}"] = {
                "reused": reused,
                "outcomes": [asdict(o) for o in outcomes],
                "seconds": time.time() - t0,
                "driven": dict(summary["driven"]),
                "params": loop.state.params.model_dump(exclude_defaults=True),
            }
            save()
            if kept is not None:
                keep(root, loop, kept)
            s = rates(outcomes)
            log(
                f"{name}: round {r + 1}: eval success {s['success']:.1%} ({time.time() - t0:.0f} s)"
            )
            if on_round is not None:
                on_round(result())
        return result()
    finally:
        loop.close()


def pct(x: float) -> str:
    return f"{100 * x:.1f}%"


def ci(c: tuple[float, float] | list[float], signed: bool = False) -> str:
    if signed:
        return f"[{100 * c[0]:+.1f}, {100 * c[1]:+.1f}]"
    return f"[{100 * c[0]:.1f}, {100 * c[1]:.1f}]"


def report(results: list[dict[str, Any]], args: argparse.Namespace, wall: float) -> str:
    who = (
        "the predictive teacher (telldrive.teachers.predictive: it searches on the intersection, "
        "and is the rule teacher elsewhere; its failures there propose predict_margin_m)"
        if args.teacher == "predictive"
        else "the rule teacher"
    )
    lines = [
        "# The teacher's closed loop: memory, reflection and lessons over rounds",
        "",
        *header(),
        f"Teacher: {who}",
        "Simulation: fast" if args.teacher == "rule" else "Simulation: batched (the default)",
        "Reflection: "
        + (
            "hindsight (each failed session replayed to its point of no return; the verified "
            "correction is written to memory instead of the expert's action)"
            if args.hindsight
            else "the expert's action as the correction"
        ),
        f"Evaluation seeds: {args.eval_seed} + k. Constraint proposals validated at "
        f"{', '.join(map(str, args.line_steps))} times their step (the best kept if it helps)"
        + (
            f"; the best, while undecided (its paired difference not negative, its interval "
            f"holding 0, some episode changed), validated on more seeds: "
            f"{', '.join(map(str, (args.validation, *args.validation_stages)))}, and kept if it "
            f"helps on the last it reached"
            if args.validation_stages
            else ""
        ),
        f"Wall time of this invocation: {wall:.0f} s (finished rounds are reused)",
        "",
        f"Per round: {args.episodes} reflection sessions (new seeds each round), updates tried "
        f"on {args.validation} validation seeds, then {args.eval} evaluation seeds that are "
        "never reflected or validated on. Round 0 is the teacher before any reflection, which "
        "is also the loop-off ablation at every round (the teacher is deterministic and "
        "the ablation never updates). 'vs off': paired success difference with the ablation on "
        "the same evaluation seeds, 95% interval. Rates with 95% Wilson intervals. 'eval "
        "reused': the round kept no update (the teacher's parameters and memory records are "
        "unchanged), so the previous round's evaluation stands: the same deterministic teacher "
        "on the same seeds. Round time: the wall time of its reflection sessions, validations "
        "and evaluation (other jobs may have shared the machine).",
        "",
    ]
    lines += ["## Targets", ""]
    for res in results:
        last = res["rounds"][-1]
        lo, hi = last["vs_off_ci95"]
        significant = lo > 0
        planned = res.get("rounds_planned", last["round"])
        of = "" if last["round"] >= planned else f" of {planned} (in progress)"
        if res["config"] == "intersection":
            ok = last["success"] >= 0.88 and significant
            lines.append(
                f"- intersection: closed loop {pct(last['success'])} after round "
                f"{last['round']}{of} (target >= 88%, significantly above the loop off at "
                f"{pct(res['off']['success'])}: paired {100 * last['vs_off']:+.1f} "
                f"{ci(last['vs_off_ci95'], True)}): {'met' if ok else 'NOT met'}"
            )
        else:
            ok = hi >= 0
            lines.append(
                f"- {res['config']}: closed loop {pct(last['success'])}{of} vs off "
                f"{pct(res['off']['success'])}, paired {100 * last['vs_off']:+.1f} "
                f"{ci(last['vs_off_ci95'], True)}: "
                + (
                    "significantly better"
                    if significant
                    else "no significant regression"
                    if ok
                    else "significant REGRESSION"
                )
            )
    lines.append("")
    for res in results:
        lines += [
            f"## {res['config']}",
            "",
            f"Scenario `{res['scenario']}`, env overrides `{json.dumps(res['env_config'])}`.",
            "",
            "| round | success | crash | timeout | vs off | parameters changed | round time |",
            "|---|---|---|---|---|---|---|",
        ]
        for row in res["rounds"]:
            params = row.get("params", {})
            lines.append(
                f"| {row['round']} | {pct(row['success'])} {ci(row['success_ci95'])} | "
                f"{pct(row['crash'])} | {pct(row['timeout'])} | "
                f"{100 * row['vs_off']:+.1f} {ci(row['vs_off_ci95'], True)} | "
                f"{', '.join(f'{k}={v:g}' for k, v in params.items()) or '-'} | "
                + (
                    "-"
                    if not row["round"]
                    else f"{row['seconds']:.0f} s" + (" (eval reused)" if row.get("reused") else "")
                )
                + " |"
            )
        lines += ["", "Updates (versioned; kept or rolled back on the validation seeds):", ""]
        for x in res["lessons"]:
            lines.append(
                f"- v{x['version']} (round {x['round']}, {x['kind']}) **{x['status']}**, paired "
                f"{100 * x['paired_diff']:+.1f} {ci(x['ci95'], True)}"
                + (
                    f" on {x['validated_on']} seeds"
                    if x.get("validated_on") not in (None, args.validation)
                    else ""
                )
                + f": {x['text']}"
            )
        off_s = res.get("off_seconds") or 0.0
        lines += [
            "",
            f"Memory records at the end: {res['memory_records']} (capacity 100). Compute: "
            f"{res['seconds'] + off_s:.0f} s ({off_s:.0f} s of it the loop-off evaluation).",
            "",
        ]
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--configs", default="intersection,intersection-dense,merge,highway")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--validation", type=int, default=100)
    ap.add_argument(
        "--validation-stages",
        type=lambda v: tuple(int(x) for x in v.split(",")) if v else (),
        default=(),
        help="larger validation sizes an undecided constraint goes on to, e.g. 200,400 "
        "(LoopConfig.validation_stages; give the run its own --runs)",
    )
    ap.add_argument("--eval", type=int, default=200)
    ap.add_argument(
        "--hindsight",
        action="store_true",
        help="reflection replays each failed session to its point of no return and writes the "
        "verified correction (telldrive.teachers.hindsight); give it its own --runs and --out",
    )
    ap.add_argument("--eval-seed", type=int, default=EVAL_SEED)
    ap.add_argument(
        "--line-steps",
        type=lambda v: tuple(int(x) for x in v.split(",")),
        default=LINE_STEPS,
        help="multiples of a constraint proposal's step to validate (1: one step, as before)",
    )
    ap.add_argument(
        "--teacher",
        choices=("rule", "predictive"),
        default="rule",
        help="the teacher in the loop (predictive: give it its own --runs and --out)",
    )
    ap.add_argument(
        "--workers",
        type=int,
        default=1,
        help="processes that drive the loop's sessions (the same results, less wall time)",
    )
    ap.add_argument("--runs", default="runs/teacher-loop")
    ap.add_argument(
        "--keep",
        default=None,
        help="also write each config's compact state to KEEP/<config>/ after every round, and "
        "restore from it what --runs lacks (commit it: the loop goes on on another machine)",
    )
    ap.add_argument("--out", default="bench/results/teacher-loop.md")
    args = ap.parse_args()
    for name in args.configs.split(","):
        if name not in CONFIGS:
            ap.error(f"--configs: unknown config {name!r}; expected {', '.join(CONFIGS)}")
    if not args.line_steps or min(args.line_steps) < 1:
        ap.error("--line-steps: positive integers, comma-separated")
    stages = (args.validation, *args.validation_stages)
    if any(b <= a for a, b in itertools.pairwise(stages)):
        ap.error(
            f"--validation-stages: ascending sizes above --validation ({args.validation}); "
            f"got {','.join(map(str, args.validation_stages))}"
        )
    for flag in ("rounds", "episodes", "validation", "eval", "workers"):
        if getattr(args, flag) < 1:
            ap.error(f"--{flag} must be at least 1")

    def log(s: str) -> None:
        print(s, flush=True)

    t0 = time.time()
    out = Path(args.out)

    def write(_: Any = None) -> None:
        # Every config under --runs, so that parallel invocations write one report.
        results = [
            json.loads(p.read_text())
            for name in CONFIGS
            if (p := Path(args.runs) / name / "result.json").exists()
        ]
        out.write_text(report(results, args, time.time() - t0))
        out.with_suffix(".json").write_text(json.dumps(results, indent=1))

    for name in args.configs.split(","):
        run_config(name, args, log, on_round=write)
    write()
    print(out.read_text())


if __name__ == "__main__":
    main()
