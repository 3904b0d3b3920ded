"""A second check of a teacher loop's result on fresh seeds: the teacher as the loop's kept
state holds it (parameters, lessons, memory) against the loop off, paired episode for episode.

``bench/teacher_loop.py`` evaluates every round on the same 200 seeds; a loop's gain of a few
points is within the interval of 200 paired episodes. This drives the loop's teacher, as
``--keep`` left it at its last finished round, and the loop-off teacher (its defaults, no
memory) on ``--episodes`` more seeds from ``--seeds``, which no loop reflects, validates or
evaluates on (the loops use 100000+, 200000+, 300000+ and 700000+), and pairs them.

    python bench/teacher_loop_check.py --state bench/results/teacher-loop-predictive-state \\
        --config intersection --teacher predictive --seeds 330000 --episodes 400 \\
        --log bench/results/teacher-loop-predictive-check.jsonl \\
        --out bench/results/teacher-loop-predictive-check.md

Resumable: outcomes are appended to ``--log`` by teacher (``off``, or the kept state's round and
fingerprint), a chunk of seeds at a time. With no round kept yet only the loop off is driven.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _report import header, paired_letters, write  # noqa: E402
from teacher_loop import CONFIGS, loop_off, restore  # noqa: E402

from telldrive.teachers.loop import LoopConfig, Outcome, TeacherLoop, drive  # noqa: E402

CHUNK = 20  # seeds driven between two writes of the log


def letter(o: Outcome) -> str:
    return "S" if o.success else "C" if o.crashed else "T"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--state", type=Path, required=True, help="a bench/teacher_loop.py --keep dir")
    ap.add_argument("--config", default="intersection", choices=sorted(CONFIGS))
    ap.add_argument("--teacher", default="predictive", choices=("rule", "predictive"))
    ap.add_argument("--seeds", type=int, default=330000, help="first seed")
    ap.add_argument("--episodes", type=int, default=400)
    ap.add_argument(
        "--workers",
        type=int,
        default=1,
        help="processes that drive the closed loop's teacher (TeacherLoop.drive: the same "
        "outcomes)",
    )
    ap.add_argument("--log", type=Path, default=Path("runs/teacher-loop-check.jsonl"))
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    if args.episodes < 1:
        ap.error("--episodes must be at least 1")
    if args.workers < 1:
        ap.error("--workers must be at least 1")
    scenario, env_config = CONFIGS[args.config]
    kept = args.state / args.config
    seeds = list(range(args.seeds, args.seeds + args.episodes))
    args.log.parent.mkdir(parents=True, exist_ok=True)
    done: dict[tuple[str, int], str] = {}
    if args.log.exists():
        for line in args.log.read_text().splitlines():
            r = json.loads(line)
            if r["config"] == args.config and r["teacher_kind"] == args.teacher:
                done[(r["teacher"], r["seed"])] = r["outcome"]
    teachers: dict[str, Any] = {"off": loop_off(args.teacher, env_config)}
    t0, driven = time.time(), 0
    with tempfile.TemporaryDirectory() as tmp:
        config = LoopConfig(
            scenario=scenario,  # type: ignore[arg-type]
            env_config=env_config,
            teacher=args.teacher,
            workers=args.workers,
        )
        root = Path(tmp) / args.config
        restore(root, kept, config, lambda s: None)
        closed_label = None
        loop = None
        if (root / "loop" / "loop_state.json").exists():
            loop = TeacherLoop(config, root / "loop")
            closed_label = f"round{loop.state.rounds_done}-{loop.fingerprint()[:12]}"
            teachers[closed_label] = loop.teacher()
        try:
            for label, teacher in teachers.items():
                todo = [s for s in seeds if (label, s) not in done]
                for k in range(0, len(todo), CHUNK):
                    chunk = todo[k : k + CHUNK]
                    found = (
                        loop.drive(chunk)
                        if loop is not None and label == closed_label
                        else drive(teacher, scenario, chunk, env_config)
                    )
                    driven += len(found)
                    with args.log.open("a") as f:
                        for o in found:
                            done[(label, o.seed)] = letter(o)
                            row = {
                                "config": args.config,
                                "teacher_kind": args.teacher,
                                "teacher": label,
                                **asdict(o),
                                "outcome": letter(o),
                            }
                            f.write(json.dumps(row) + "\n")
        finally:
            if loop is not None:
                loop.close()
    runs = {label: "".join(done[(label, s)] for s in seeds) for label in teachers}
    base = runs["off"]
    lines = [
        f"# The teacher loop's result on fresh seeds: {args.config}, {args.teacher} teacher",
        "",
        *header("  "),
        "",
        f"Seeds {args.seeds}+k ({args.episodes} episodes), never reflected, validated or "
        f"evaluated on by a loop. The loop off: the {args.teacher} teacher with its defaults and "
        f"no memory. The closed loop: the teacher as `{kept}` holds it (its last finished "
        "round's parameters, lessons and memory). Success [95% Wilson interval], crashes / "
        "timeouts, and the paired difference with the loop off (95% interval):",
        "",
        "| teacher | success | crash / timeout | against the loop off | episodes that differ |",
        "|---|---|---|---|---|",
    ]
    seed_range = range(args.seeds, args.seeds + args.episodes)
    for label, x in runs.items():
        name = "loop off" if label == "off" else f"closed loop ({label.split('-')[0]})"
        lines.append(f"| {name} | {' | '.join(paired_letters(x, base, seed_range))} |")
    if closed_label is None:
        lines += ["", f"No round is kept in `{kept}` yet: only the loop off was driven."]
    lines += ["", f"Wall time of this invocation: {time.time() - t0:.0f} s for {driven} episodes."]
    write(args.out, lines)


if __name__ == "__main__":
    main()
