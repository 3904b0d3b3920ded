"""teacher-only with its closed loop: rounds of drive, reflect, validate before the test, on
seeds the test never uses, resumable by round; the test drives the teacher the loop left."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

from telldrive.experiments import cells, parse_config
from telldrive.experiments.methods import Stop, run_teacher

LOOP = {"loop_rounds": 1, "loop_episodes": 4, "loop_validation_episodes": 4}


def _spec(loop: dict[str, Any]) -> dict[str, Any]:
    cfg = parse_config(
        {
            "name": "t",
            "methods": ["teacher-only"],
            "scenarios": ["intersection"],
            "seeds": [0],
            "steps": 100,
            "env_config": {"duration": 6},
            "eval": {"episodes": 4, "heldout_episodes": 0},
            "overrides": {"teacher-only": loop},
        }
    )
    (cell,) = cells(cfg)
    return cell.spec


def _run(cell: Path, loop: dict[str, Any]) -> dict[str, Any]:
    phases: list[tuple[int, str]] = []
    out = run_teacher(cell, _spec(loop), lambda n, phase: phases.append((n, phase)), Stop())
    out["phases"] = phases
    return out


def test_the_loop_runs_before_the_test_and_resumes_by_round(tmp_path: Path) -> None:
    cell = tmp_path / "cell"
    cell.mkdir()
    first = _run(cell, LOOP)
    assert first["loop"]["rounds"] == 1
    assert first["phases"][0] == (0, "loop")
    state = json.loads((cell / "loop" / "loop_state.json").read_text())
    assert state["rounds_done"] == 1
    assert len(first["final"]["outcomes"]) == 4
    assert not (cell / "loop.round").exists()  # no round in progress
    # The same cell asked for one more round: round 0 is kept, round 1 is driven.
    (cell / "loop" / "marker").write_text("round 0's state")
    second = _run(cell, {**LOOP, "loop_rounds": 2})
    assert second["loop"]["rounds"] == 2
    assert [p for p in second["phases"] if p[1] == "loop"] == [(1, "loop")]
    assert (cell / "loop" / "marker").exists()
    # A round interrupted half-way starts again from the copy taken at its start.
    shutil.copytree(cell / "loop", cell / "loop.round")
    (cell / "loop" / "half-way").write_text("written by an interrupted round")
    third = _run(cell, {**LOOP, "loop_rounds": 2})
    assert not (cell / "loop" / "half-way").exists()
    assert third["loop"] == second["loop"]
    timing = ("decision_ms",)
    assert {k: v for k, v in third["final"].items() if k not in timing} == {
        k: v for k, v in second["final"].items() if k not in timing
    }


def test_without_rounds_the_rule_teacher_is_tested_as_it_is(tmp_path: Path) -> None:
    plain = _run(tmp_path, {})
    assert "loop" not in plain
    assert not (tmp_path / "loop").exists()
