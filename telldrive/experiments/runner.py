"""Run a grid: one worker process per cell, ``jobs`` at a time, one progress bar for all.

``results/<name>/cells/<scenario>/<method>/seed<k>/`` holds a cell: ``cell.json`` (its spec),
``result.json`` once finished, checkpoints, ``progress.json``, ``events.jsonl``, ``worker.log``.
A finished cell is skipped; an unfinished one resumes from its checkpoint. A cell whose
``cell.json`` differs from what the config asks for now is an error (before anything runs):
its numbers would not be the config's.
"""

from __future__ import annotations

import collections
import datetime as dt
import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

from telldrive.experiments.config import Cell, ExperimentConfig, ExperimentConfigError, cells
from telldrive.experiments.methods import BUSY, DONE, INTERRUPTED
from telldrive.experiments.report import cell_dir, write_report
from telldrive.experiments.versions import versions

GRACE_S = 60.0  # a stopped worker's time to leave its checkpoint before it is killed


@dataclass
class GridOutcome:
    exp_dir: Path
    planned: int
    skipped: list[str] = field(default_factory=list)
    done: list[str] = field(default_factory=list)
    failed: dict[str, str] = field(default_factory=dict)
    interrupted: list[str] = field(default_factory=list)
    stopped: bool = False
    outputs: dict[str, Path] = field(default_factory=dict)

    @property
    def exit_code(self) -> int:
        if self.stopped or self.interrupted:
            return 130
        return 1 if self.failed else 0


def _first_difference(old: Any, new: Any, path: str = "") -> str:
    if isinstance(old, dict) and isinstance(new, dict):
        for k in sorted(set(old) | set(new)):
            if old.get(k) != new.get(k):
                return _first_difference(old.get(k), new.get(k), f"{path}.{k}" if path else k)
    return f"{path}: {json.dumps(old)} -> {json.dumps(new)}"


def _set_fields(x: Any) -> Any:
    """``x`` without its None-valued keys, at every depth: an optional field added to the
    config later (None by default) does not make the cells recorded before it look foreign."""
    if isinstance(x, dict):
        return {k: _set_fields(v) for k, v in x.items() if v is not None}
    if isinstance(x, list):
        return [_set_fields(v) for v in x]
    return x


def plan(cfg: ExperimentConfig, out_root: Path) -> tuple[Path, list[Cell]]:
    """The experiment directory and its cells; refuses cells run with another config."""
    exp_dir = Path(out_root) / cfg.name
    grid = cells(cfg)
    for c in grid:
        path = cell_dir(exp_dir, c) / "cell.json"
        if path.exists():
            old = json.loads(path.read_text()).get("inputs")
            if _set_fields(old) != _set_fields(c.inputs):
                raise ExperimentConfigError(
                    "",
                    f"{path.parent} was run with another config "
                    f"({_first_difference(old, c.inputs)}); use another name or "
                    "--out, or delete that cell's directory to run it again",
                )
    return exp_dir, grid


def is_finished(exp_dir: Path, c: Cell) -> bool:
    return (cell_dir(exp_dir, c) / "result.json").exists()


def write_experiment_json(
    cfg: ExperimentConfig, exp_dir: Path, grid: list[Cell], config_path: Path | None
) -> None:
    record = {
        "config": cfg.model_dump(mode="json"),
        "config_file": str(config_path) if config_path else None,
        "config_text": config_path.read_text() if config_path else None,
        "command": sys.argv,
        "written": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        "versions": versions(),
        "cells": {c.key: "finished" if is_finished(exp_dir, c) else "unfinished" for c in grid},
    }
    (exp_dir / "experiment.json").write_text(json.dumps(record, indent=2) + "\n")


class _Running:
    def __init__(self, cell: Cell, path: Path, proc: subprocess.Popen[bytes], log: TextIO):
        self.cell, self.path, self.proc, self.log = cell, path, proc, log

    def step(self) -> int:
        try:
            return int(json.loads((self.path / "progress.json").read_text())["step"])
        except (OSError, ValueError, KeyError):
            return 0


def _start(cell: Cell, path: Path) -> _Running:
    path.mkdir(parents=True, exist_ok=True)
    spec_path = path / "cell.json"
    if not spec_path.exists():
        spec_path.write_text(json.dumps(cell.spec, indent=1))
    log = (path / "worker.log").open("a")
    log.write(f"=== {dt.datetime.now(dt.UTC).isoformat(timespec='seconds')} start\n")
    log.flush()
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "telldrive.experiments.worker", str(path)],
        stdout=log,
        stderr=subprocess.STDOUT,
        env=env,
    )
    return _Running(cell, path, proc, log)


def _summary_line(exp_dir: Path, c: Cell) -> str:
    try:
        r = json.loads((cell_dir(exp_dir, c) / "result.json").read_text())
    except (OSError, ValueError):
        return f"done {c.key}"
    f = r["final"]
    resumed = ""
    if r.get("resumed_from"):
        total = r.get("wall_s_total")
        before = f" ({total:.0f} s with the earlier starts)" if total is not None else ""
        resumed = f"{before}, resumed at step {r['resumed_from']}"
    return (
        f"done {c.key}: success {f['success_rate']:.0%}, reward {f['mean_return']:.2f}, "
        f"{r['wall_s']:.0f} s{resumed}"
    )


def _last_error(path: Path) -> str:
    try:
        events = [json.loads(x) for x in (path / "events.jsonl").read_text().splitlines()]
    except (OSError, ValueError):
        return "no events"
    failed = [e for e in events if e.get("event") == "failed"]
    return failed[-1]["error"] if failed else "exited without a result"


def run_grid(
    cfg: ExperimentConfig,
    out_root: Path,
    jobs: int,
    progress: bool = True,
    config_path: Path | None = None,
    echo: Any = None,
) -> GridOutcome:
    """Run every unfinished cell of the grid, then write the report from all finished cells."""
    from tqdm import tqdm

    say = echo or (lambda s: print(s, file=sys.stderr))
    exp_dir, grid = plan(cfg, out_root)
    exp_dir.mkdir(parents=True, exist_ok=True)
    write_experiment_json(cfg, exp_dir, grid, config_path)
    outcome = GridOutcome(exp_dir, len(grid))
    todo = collections.deque(c for c in grid if not is_finished(exp_dir, c))
    outcome.skipped = [c.key for c in grid if is_finished(exp_dir, c)]
    say(
        f"{cfg.name}: {len(grid)} cells; {len(outcome.skipped)} finished earlier (skipped), "
        f"{len(todo)} to run, {jobs} at a time; results in {exp_dir}"
    )
    total = sum(c.steps for c in grid)
    by_steps = total > 0
    finished_steps = sum(c.steps for c in grid if c.key in set(outcome.skipped))
    bar = tqdm(
        total=total if by_steps else len(grid),
        initial=finished_steps if by_steps else len(outcome.skipped),
        unit="step" if by_steps else "cell",
        desc=cfg.name,
        disable=not progress,
        dynamic_ncols=True,
        file=sys.stderr,
    )
    note = bar.write if progress else say
    running: list[_Running] = []
    cells_done = len(outcome.skipped)

    def on_term(signum: int, frame: Any) -> None:
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, on_term)
    try:
        while todo or running:
            while todo and len(running) < jobs:
                c = todo.popleft()
                running.append(_start(c, cell_dir(exp_dir, c)))
            time.sleep(0.5)
            for r in list(running):
                rc = r.proc.poll()
                if rc is None:
                    continue
                running.remove(r)
                r.log.close()
                key = r.cell.key
                if rc == DONE and is_finished(exp_dir, r.cell):
                    outcome.done.append(key)
                    finished_steps += r.cell.steps
                    cells_done += 1
                    note(_summary_line(exp_dir, r.cell))
                elif rc in (INTERRUPTED, -signal.SIGTERM, -signal.SIGINT):
                    outcome.interrupted.append(key)
                    note(f"interrupted {key} (its checkpoint stands; run again to resume)")
                elif rc == BUSY:
                    outcome.failed[key] = "another process is running this cell"
                    note(f"busy {key}: another process is running this cell")
                else:
                    outcome.failed[key] = _last_error(r.path)
                    note(f"FAILED {key}: {outcome.failed[key]} (see {r.path / 'worker.log'})")
            if by_steps:
                bar.n = min(finished_steps + sum(r.step() for r in running), total)
            else:
                bar.n = cells_done
            bar.set_postfix_str(
                f"cells {cells_done}/{len(grid)}, running {len(running)}"
                + (f", failed {len(outcome.failed)}" if outcome.failed else "")
            )
            bar.refresh()
    except KeyboardInterrupt:
        outcome.stopped = True
        note("stopping: the running cells keep their last checkpoint; run again to resume")
        _stop_all(running)
        outcome.interrupted += [r.cell.key for r in running]
    finally:
        signal.signal(signal.SIGTERM, previous)
        bar.close()
        for r in running:
            r.log.close()
    outcome.outputs = write_report(cfg, exp_dir, grid)
    write_experiment_json(cfg, exp_dir, grid, config_path)
    return outcome


def _stop_all(running: list[_Running]) -> None:
    for r in running:
        if r.proc.poll() is None:
            r.proc.send_signal(signal.SIGTERM)
    deadline = time.monotonic() + GRACE_S
    for r in running:
        try:
            r.proc.wait(timeout=max(deadline - time.monotonic(), 0.1))
        except subprocess.TimeoutExpired:
            r.proc.kill()
            r.proc.wait()
