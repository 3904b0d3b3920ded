"""How far the teacher's memory transfers: a finished teacher loop's teacher on its validation
seeds, with memory read from lower cosine similarities than the default.

    python bench/memory_similarity.py --loop runs/teacher-loop-hindsight/intersection/loop \
        --scenario intersection --similarities 0.95,0.9,0.85,0.8

The loop's state (parameters, kept lessons) and a copy of its memory (SQLite's backup API, so a
loop still running is not disturbed) drive ``--episodes`` validation episodes (seeds
``--seed`` + k, the loop's validation seeds by default: evaluation seeds stay untouched) once per
similarity threshold.
"""

from __future__ import annotations

import argparse
import sqlite3
import sys
import tempfile
from pathlib import Path

from _report import header  # bench/ (the script's own folder)

from telldrive.memory import MemoryStore, StoreConfig
from telldrive.teachers.loop import LoopState, drive, wilson
from telldrive.teachers.rule import RuleTeacher


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--loop", type=Path, required=True, help="a TeacherLoop root")
    ap.add_argument("--scenario", default="intersection")
    ap.add_argument("--similarities", default="0.95,0.9,0.85,0.8")
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--seed", type=int, default=200_000, help="the loop's validation seeds")
    args = ap.parse_args(argv)
    state_path, db = args.loop / "loop_state.json", args.loop / "memory.sqlite3"
    if not state_path.exists() or not db.exists():
        ap.error(f"--loop {args.loop}: no loop_state.json and memory.sqlite3 there")
    sims = [float(x) for x in args.similarities.split(",")]
    if args.episodes < 1 or not all(0 < x <= 1 for x in sims):
        ap.error("--episodes must be >= 1 and --similarities in (0, 1]")
    state = LoopState.load(state_path)
    with tempfile.TemporaryDirectory() as tmp:
        copy = Path(tmp) / "memory.sqlite3"
        src, dst = sqlite3.connect(db), sqlite3.connect(copy)
        try:
            src.backup(dst)
        finally:
            dst.close()
            src.close()
        store = MemoryStore(StoreConfig(db_path=str(copy), capacity=10**6)).open()
        try:
            records = store.table_counts().get(args.scenario, 0)
            lines = [f"# Memory similarity: {args.scenario}", "", *header("  "), ""]
            lines += [
                f"Loop `{args.loop}` after {state.rounds_done} rounds: {records} memory records, "
                f"parameters {state.params.model_dump(exclude_defaults=True)}; "
                f"{args.episodes} episodes, seeds {args.seed}+k.",
                "",
                "| memory read from similarity | success | crash | timeout |",
                "|---|---|---|---|",
            ]
            seeds = range(args.seed, args.seed + args.episodes)
            for sim in sims:
                teacher = RuleTeacher(
                    params=state.params,
                    memory=store,
                    lessons=state.kept_texts(),
                    memory_similarity=sim,
                )
                outs = drive(teacher, args.scenario, seeds, {})  # type: ignore[arg-type]
                k, n = sum(o.success for o in outs), len(outs)
                lo, hi = wilson(k, n)
                crashes = sum(o.crashed for o in outs)
                lines.append(
                    f"| {sim:g} | {k / n:.0%} [{lo:.0%}, {hi:.0%}] | {crashes / n:.0%} | "
                    f"{(n - k - crashes) / n:.0%} |"
                )
                print(lines[-1], file=sys.stderr, flush=True)
        finally:
            store.close()
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
