"""bench/paper_grid.py: a real grid's finished cells are saved without their checkpoints,
restored on a fresh results folder (where the experiment then counts them finished), and a
restore never overwrites a cell that is there."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import yaml

BENCH = Path(__file__).resolve().parents[2] / "bench"


def _grid() -> Any:
    spec = importlib.util.spec_from_file_location("bench_paper_grid", BENCH / "paper_grid.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _check(config: Path, results: Path) -> str:
    cmd = [sys.executable, "-m", "telldrive.cli", "experiment", str(config)]
    out = subprocess.run(
        [*cmd, "--out", str(results), "--check"], capture_output=True, text=True, check=True
    )
    return out.stdout


def test_saved_cells_come_back_finished_on_a_fresh_machine(tmp_path: Path) -> None:
    grid = _grid()
    config = tmp_path / "g.yaml"
    config.write_text(
        yaml.safe_dump(
            {
                "name": "g",
                "methods": ["teacher-only", "v-ppo"],
                "scenarios": ["merge"],
                "seeds": [0],
                "steps": 64,
                "env_config": {"duration": 5},
                "eval": {"episodes": 3, "heldout_episodes": 0, "every": 64, "curve_episodes": 1},
                "overrides": {"v-ppo": {"rollout_steps": 32, "batch_size": 16}},
            }
        )
    )
    results, dest = tmp_path / "results", tmp_path / "saved"
    rc = grid.run(config, results, dest, jobs=1, methods="teacher-only")
    assert rc == 0
    exp = results / "g"
    cell = Path("cells/merge/teacher-only/seed0")
    assert sorted(p.name for p in (dest / cell).iterdir()) == ["cell.json", "result.json"]
    assert not (dest / "cells/merge/v-ppo").exists()  # not asked for, not run
    # the report of the whole config, from the finished cells
    assert "Teacher only (rule)" in (dest / "table.md").read_text()
    # A fresh machine: nothing in results; restore brings the finished cell back.
    fresh = tmp_path / "fresh"
    assert grid.restore(dest, fresh / "g") == 1
    listing = _check(config, fresh)
    assert "merge/teacher-only/seed0" in listing and "finished" in listing
    assert json.loads((fresh / "g" / cell / "result.json").read_text()) == json.loads(
        (exp / cell / "result.json").read_text()
    )
    # A restore never overwrites what is there, finished or not.
    (fresh / "g" / cell / "result.json").write_text('{"mine": 1}')
    assert grid.restore(dest, fresh / "g") == 0
    assert json.loads((fresh / "g" / cell / "result.json").read_text()) == {"mine": 1}
    (fresh / "g" / cell / "result.json").unlink()
    assert grid.restore(dest, fresh / "g") == 0  # cell.json there: unfinished work, left alone
