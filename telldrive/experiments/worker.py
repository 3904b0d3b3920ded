"""One cell in its own process: ``python -m telldrive.experiments.worker CELL_DIR``.

Reads ``cell.json``, trains and evaluates, writes ``result.json`` (atomically) last. Meanwhile
``progress.json`` holds the env steps done (the grid's progress view reads it) and
``events.jsonl`` records every start (with the step it resumed from), interruption and end.

Exit codes: 0 done, 3 interrupted (the checkpoint stands; run again to resume), 4 another
process holds the cell, 1 failed (the traceback is in ``worker.log``).
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import signal
import sys
import time
import traceback
from pathlib import Path
from typing import Any

from telldrive.experiments.methods import (
    BUSY,
    DONE,
    FAILED,
    INTERRUPTED,
    RUNNERS,
    Interrupted,
    Stop,
    atomic_write,
)


def event(cell_dir: Path, name: str, **fields: Any) -> None:
    record = {"event": name, "time": time.time(), "pid": os.getpid(), **fields}
    with (cell_dir / "events.jsonl").open("a") as f:
        f.write(json.dumps(record) + "\n")


class Progress:
    """Writes ``progress.json`` at most once a second (and on every phase change), with the
    cell's wall time so far: this start's plus that of the starts before it, as their last
    ``progress.json`` left it (so a worker killed outright loses at most a second of it)."""

    def __init__(self, cell_dir: Path, total: int) -> None:
        self.path = cell_dir / "progress.json"
        self.total = total
        self.last = 0.0
        self.phase = ""
        self.step = 0
        self.t0 = time.monotonic()
        self.before = 0.0  #: wall seconds of the earlier starts
        with contextlib.suppress(OSError, ValueError, AttributeError, TypeError):
            earlier = json.loads(self.path.read_text())
            self.before = float(earlier.get("wall_s", 0.0))
            self.step = int(earlier.get("step", 0))  # until this start reports its own

    def wall_s(self) -> float:
        return self.before + time.monotonic() - self.t0

    def __call__(self, step: int, phase: str) -> None:
        now = time.monotonic()
        if phase == self.phase and now - self.last < 1.0:
            return
        self.last, self.phase, self.step = now, phase, step
        self.write()

    def write(self) -> None:
        record = {"step": self.step, "total": self.total, "phase": self.phase}
        atomic_write(self.path, json.dumps({**record, "wall_s": round(self.wall_s(), 3)}))


def run_cell(cell_dir: Path) -> int:
    from telldrive.experiments.versions import versions

    lock = (cell_dir / ".lock").open("w")
    try:
        fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        print(f"{cell_dir}: another process is running this cell", file=sys.stderr)
        return BUSY
    spec = json.loads((cell_dir / "cell.json").read_text())
    stop = Stop()

    def on_signal(signum: int, frame: Any) -> None:
        stop.set()

    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, on_signal)
    # what runs is the code as this process imports it now, not the checkout's at the end
    started_with = versions()
    total = int(spec["steps"]) if spec["method"] != "teacher-only" else 0
    progress = Progress(cell_dir, total)
    event(cell_dir, "start", method=spec["method"])
    t0 = time.perf_counter()
    try:
        result = RUNNERS[spec["method"]](cell_dir, spec, progress, stop)
    except Interrupted:
        progress.write()
        event(cell_dir, "interrupted", wall_s=round(progress.wall_s(), 3))
        print(f"{cell_dir}: interrupted; the last checkpoint stands", file=sys.stderr)
        return INTERRUPTED
    except Exception as exc:
        traceback.print_exc()
        event(cell_dir, "failed", error=f"{type(exc).__name__}: {exc}"[:500])
        return FAILED
    result.update(
        cell=f"{spec['scenario']}/{spec['method']}/seed{spec['seed']}",
        method=spec["method"],
        scenario=spec["scenario"],
        seed=spec["seed"],
        wall_s=time.perf_counter() - t0,
        # every start's together (the time between an interruption and the next start is not)
        wall_s_total=progress.before + time.perf_counter() - t0,
        versions=started_with,
    )
    atomic_write(cell_dir / "result.json", json.dumps(result, indent=1))
    event(cell_dir, "done", resumed_from=result.get("resumed_from"), steps=result.get("steps"))
    return DONE


def main(argv: list[str] | None = None) -> None:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1:
        print("usage: python -m telldrive.experiments.worker CELL_DIR", file=sys.stderr)
        raise SystemExit(2)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    raise SystemExit(run_cell(Path(args[0])))


if __name__ == "__main__":
    main()
