"""teacher-only with its closed loop: rounds of drive, reflect, validate before the test, on
seeds the test never uses, resumable by round; the test drives the teacher the loop left."""

from __future__ import annotations

import json
import shutil
import sqlite3
from pathlib import Path
from typing import Any

import pytest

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


def _hits(cell: Path) -> list[tuple[int, int]]:
    with sqlite3.connect(cell / "loop" / "memory.sqlite3") as db:
        return db.execute("SELECT id, hit_count FROM memories ORDER BY id").fetchall()


def _remember_test_scenes(cell: Path) -> None:
    """Memories of the first test episode's scenes (a crash after each), as if the loop had
    written them: the test's teacher then finds them."""
    from telldrive.evaluation import make_chooser, run_episodes
    from telldrive.memory.store import MemoryStore, StoreConfig
    from telldrive.schemas import MemoryCreate

    traces: list[Any] = []
    rule, _ = make_chooser("rule", 0)
    list(run_episodes("intersection", rule, 1, 10_000, {"duration": 6}, on_episode=traces.append))
    items = [
        MemoryCreate(scenario="intersection", scene=scene, action=action, crashed=True)
        for scene, action in zip(traces[0].scenes[:3], traces[0].actions, strict=False)
    ]
    store = MemoryStore(
        StoreConfig(db_path=str(cell / "loop" / "memory.sqlite3"), capacity=100)
    ).open()
    try:
        store.add(items)
    finally:
        store.close()


def _same(a: dict[str, Any], b: dict[str, Any]) -> bool:
    timing = ("decision_ms",)
    return {k: v for k, v in a.items() if k not in timing} == {
        k: v for k, v in b.items() if k not in timing
    }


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
    # The test reads the loop's memory and leaves it as it was (no hit counts written).
    _remember_test_scenes(cell)
    hits = _hits(cell)
    assert hits and all(n == 0 for _, n in hits)
    again = _run(cell, LOOP)
    assert [p for p in again["phases"] if p[1] == "loop"] == []
    assert _hits(cell) == hits
    # Two copies of the cell asked for one more round: round 0 is kept, round 1 is driven;
    # on the copy, round 1 is interrupted half-way and starts again from its start.
    other = tmp_path / "other"
    shutil.copytree(cell, other)
    second = _run(cell, {**LOOP, "loop_rounds": 2})
    assert second["loop"]["rounds"] == 2
    assert [p for p in second["phases"] if p[1] == "loop"] == [(1, "loop")]
    shutil.copytree(other / "loop", other / "loop.round")  # taken as round 1 started
    (other / "loop" / "loop_state.json").write_text('{"written": "half-way"}')
    resumed = _run(other, {**LOOP, "loop_rounds": 2})
    assert [p for p in resumed["phases"] if p[1] == "loop"] == [(1, "loop")]
    assert resumed["loop"] == second["loop"]
    assert _same(resumed["final"], second["final"])
    assert _hits(other) == _hits(cell)
    assert not (other / "loop.round").exists()
    # the log is part of the round's copy: the redone round is logged once
    log = (cell / "loop" / "loop.log").read_text()
    assert (other / "loop" / "loop.log").read_text() == log


def test_a_first_round_interrupted_starts_from_nothing(tmp_path: Path) -> None:
    clean, cut = tmp_path / "clean", tmp_path / "cut"
    clean.mkdir()
    want = _run(clean, LOOP)
    (cut / "loop.round").mkdir(parents=True)  # taken as round 0 started: an empty folder
    (cut / "loop").mkdir()
    (cut / "loop" / "loop_state.json").write_text('{"written": "half-way"}')
    got = _run(cut, LOOP)
    assert got["loop"] == want["loop"]
    assert _same(got["final"], want["final"])
    assert (cut / "loop" / "loop.log").read_text() == (clean / "loop" / "loop.log").read_text()


def test_a_loop_state_without_its_memory_is_refused(tmp_path: Path) -> None:
    (tmp_path / "loop").mkdir()
    (tmp_path / "loop" / "loop_state.json").write_text("{}")
    with pytest.raises(RuntimeError, match="not its memory"):
        _run(tmp_path, LOOP)


def test_without_rounds_the_rule_teacher_is_tested_as_it_is(tmp_path: Path) -> None:
    plain = _run(tmp_path, {})
    assert "loop" not in plain
    assert not (tmp_path / "loop").exists()
