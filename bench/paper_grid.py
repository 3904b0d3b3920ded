"""The paper's grid across sittings: run it, keep its compact results in the repository, and
bring them back on a fresh machine.

    python bench/paper_grid.py run [--jobs 1] [--methods dqn,a2c]   # restore, run, save
    python bench/paper_grid.py save      # finished cells -> bench/results/paper-grid/
    python bench/paper_grid.py restore   # bench/results/paper-grid/ -> results/paper/

A finished cell of `telldrive experiment experiments/paper.yaml` (results/paper/cells/...)
is kept as its ``cell.json`` (what it ran: the spec and the config's words) and its
``result.json`` (metrics, curve, outcomes, timings); teacher-only's closed loop adds its
``loop/loop_state.json`` (parameters, lessons, validation outcomes) and ``loop/loop.log``; beside
them the report of the full config from every finished cell (``table.md``, ``table.csv``,
figures). No checkpoint, model, replay buffer or memory database is kept (a restored
teacher-only cell is finished; to test it again, delete its folder: its loop runs again).
``restore`` copies the cells back without overwriting a cell that is already there, so
that the experiment skips them
(``telldrive experiment`` treats a cell with a ``result.json`` as finished) and its report can
be written from them (``--report-only``). ``run`` restores, runs the experiment (all of it, or
only ``--methods``: a config of those methods under the same name, whose cells are the same
cells), then saves.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "experiments" / "paper.yaml"
RESULTS = ROOT / "results"
KEEP = ("cell.json", "result.json", "loop/loop_state.json", "loop/loop.log")
REPORT = ("table.md", "table.csv")


def experiment_dir(results: Path, config: Path) -> Path:
    return results / str(yaml.safe_load(config.read_text())["name"])


def finished_cells(exp_dir: Path) -> list[Path]:
    return sorted(p.parent for p in (exp_dir / "cells").glob("*/*/seed*/result.json"))


def report(config: Path, results: Path) -> int:
    """The experiment's table and figures from every finished cell of the full config (a
    ``--methods`` run writes its own methods' only)."""
    cmd = [sys.executable, "-m", "telldrive.cli", "experiment", str(config)]
    rc = subprocess.call([*cmd, "--out", str(results), "--report-only", "--no-progress"], cwd=ROOT)
    if rc != 0:
        print(f"the report of {config} failed (exit status {rc})", file=sys.stderr)
    return rc


def _wait(proc: subprocess.Popen[bytes]) -> int:
    """The experiment's exit status; Ctrl-C reaches it too (same process group), and it stops
    its cells, keeps their checkpoints and writes its table before it exits: wait for that."""
    while True:
        try:
            return proc.wait()
        except KeyboardInterrupt:
            continue


def save(exp_dir: Path, dest: Path) -> int:
    """Copy the compact files of every finished cell (and the report) into ``dest``."""
    n = 0
    dest.mkdir(parents=True, exist_ok=True)
    for cell in finished_cells(exp_dir):
        rel = cell.relative_to(exp_dir)
        for name in KEEP:
            src = cell / name
            if src.exists():
                (dest / rel / name).parent.mkdir(parents=True, exist_ok=True)
                shutil.copy2(src, dest / rel / name)
        n += 1
    for name in REPORT:
        if (exp_dir / name).exists():
            shutil.copy2(exp_dir / name, dest / name)
    for fig in exp_dir.glob("*.png"):
        shutil.copy2(fig, dest / fig.name)
    print(f"saved {n} finished cells to {dest}")
    return n


def restore(src: Path, exp_dir: Path) -> int:
    """Copy saved cells back where the experiment looks for them; never over a cell there."""
    n = 0
    for result in sorted(src.glob("cells/*/*/seed*/result.json")):
        cell = result.parent
        target = exp_dir / cell.relative_to(src)
        if (target / "result.json").exists():
            continue
        if target.exists() and any(target.iterdir()):
            print(f"left alone (unfinished work there): {target}", file=sys.stderr)
            continue
        for name in KEEP:
            if (cell / name).exists():
                (target / name).parent.mkdir(parents=True, exist_ok=True)
                shutil.copy2(cell / name, target / name)
        n += 1
    print(f"restored {n} finished cells into {exp_dir}")
    return n


def run(config: Path, results: Path, dest: Path, jobs: int, methods: str | None) -> int:
    exp_dir = experiment_dir(results, config)
    restore(dest, exp_dir)
    use = config
    with tempfile.TemporaryDirectory() as tmp:
        if methods:
            data = yaml.safe_load(config.read_text())
            wanted = methods.split(",")
            unknown = sorted(set(wanted) - set(data["methods"]))
            if unknown:
                print(f"--methods: not in {config.name}: {', '.join(unknown)}", file=sys.stderr)
                return 2
            data["methods"] = [m for m in data["methods"] if m in wanted]
            use = Path(tmp) / config.name
            use.write_text(yaml.safe_dump(data, sort_keys=False))
        cmd = [sys.executable, "-m", "telldrive.cli", "experiment", str(use)]
        cmd += ["--out", str(results), "--jobs", str(jobs), "--no-progress"]
        try:
            rc = _wait(subprocess.Popen(cmd, cwd=ROOT))
        finally:
            report(config, results)
            save(exp_dir, dest)
    return rc


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("action", choices=["run", "save", "restore"])
    ap.add_argument("--config", type=Path, default=CONFIG)
    ap.add_argument("--results", type=Path, default=RESULTS, help="telldrive experiment --out")
    ap.add_argument("--dest", type=Path, default=ROOT / "bench" / "results" / "paper-grid")
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--methods", default=None, help="only these methods' cells (comma list)")
    args = ap.parse_args()
    args.config, args.results, args.dest = (
        p.resolve() for p in (args.config, args.results, args.dest)
    )
    exp_dir = experiment_dir(args.results, args.config)
    if args.action == "save":
        report(args.config, args.results)
        save(exp_dir, args.dest)
        return 0
    if args.action == "restore":
        restore(args.dest, exp_dir)
        return 0
    return run(args.config, args.results, args.dest, args.jobs, args.methods)


if __name__ == "__main__":
    sys.exit(main())
