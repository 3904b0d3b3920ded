"""bench/dagger.py: the teacher labels the student's own states; a run stopped after an
iteration and invoked again with more iterations goes on from its --dir and ends as one
uninterrupted run does; labelled seeds that overlap the test seeds are refused."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path
from typing import Any

import pytest

BENCH = Path(__file__).resolve().parents[2] / "bench"


def _dagger() -> Any:
    sys.path.insert(0, str(BENCH))  # the script imports bench/_report
    spec = importlib.util.spec_from_file_location("bench_dagger", BENCH / "dagger.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _argv(run: Path, log: Path, iterations: int) -> list[str]:
    return [
        "--teacher",
        "rule",
        "--iterations",
        str(iterations),
        "--episodes",
        "3",
        "--epochs",
        "2",
        "--test-episodes",
        "3",
        "--workers",
        "1",
        "--dir",
        str(run),
        "--log",
        str(log),
    ]


def test_resumed_run_equals_uninterrupted_and_labels_the_students_states(tmp_path: Path) -> None:
    dagger = _dagger()
    assert dagger.main(_argv(tmp_path / "a", tmp_path / "a.json", 2)) == 0
    assert dagger.main(_argv(tmp_path / "b", tmp_path / "b.json", 1)) == 0
    assert dagger.main(_argv(tmp_path / "b", tmp_path / "b.json", 2)) == 0  # goes on
    a = json.loads((tmp_path / "a.json").read_text())
    b = json.loads((tmp_path / "b.json").read_text())
    assert [i["iteration"] for i in a["iterations"]] == [0, 1, 2]
    assert [i["driven_by"] for i in a["iterations"]] == ["teacher", "student", "student"]
    for x, y in zip(a["iterations"], b["iterations"], strict=True):
        for key in ("seeds", "states", "labelled_total", "student_agrees_with_labels"):
            assert x[key] == y[key]
        assert x["final"]["outcomes"] == y["final"]["outcomes"]
        assert x["heldout"]["outcomes"] == y["heldout"]["outcomes"]
    its = a["iterations"]
    assert its[1]["seeds"] == [940_003, 940_005]  # new episodes every iteration
    assert its[2]["labelled_total"] == sum(i["states"] for i in its)  # labels aggregate
    # the cell format bench/pair_cells.py reads
    assert a["final"] == its[-1]["final"] and a["final"]["seed"] == 10_000
    assert len(a["final"]["outcomes"]) == 3


def test_refuses_seeds_that_overlap_the_test_and_another_setup(tmp_path: Path) -> None:
    dagger = _dagger()
    with pytest.raises(SystemExit):
        dagger.main([*_argv(tmp_path / "a", tmp_path / "a.json", 1), "--seed", "9999"])
    assert dagger.main(_argv(tmp_path / "a", tmp_path / "a.json", 0)) == 0
    with pytest.raises(SystemExit):  # the same --dir with other settings: not mixed
        dagger.main([*_argv(tmp_path / "a", tmp_path / "a.json", 1), "--epochs", "3"])


def test_lappo_from_imitator_starts_from_the_dagger_student(tmp_path: Path) -> None:
    """bench/lappo_from_imitator.py refits the DAgger run's last student (its tests are the
    run's), trains la-ppo from it, writes a cell-format result, and never overwrites a run."""
    dagger = _dagger()
    assert dagger.main(_argv(tmp_path / "d", tmp_path / "d.json", 1)) == 0
    spec = importlib.util.spec_from_file_location("bench_lfi", BENCH / "lappo_from_imitator.py")
    assert spec is not None and spec.loader is not None
    lfi = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(lfi)
    run = next((tmp_path / "d").iterdir())
    argv = ["--dagger-run", str(run), "--seed", "0", "--steps", "1600"]
    log = tmp_path / "r.json"
    assert lfi.main([*argv, "--out", str(tmp_path / "run"), "--log", str(log)]) == 0
    got = json.loads(log.read_text())
    last = json.loads((tmp_path / "d.json").read_text())["iterations"][-1]
    assert got["imitator"]["final"]["outcomes"] == last["final"]["outcomes"]
    assert got["imitator"]["heldout"]["outcomes"] == last["heldout"]["outcomes"]
    assert len(got["final"]["outcomes"]) == 3 and got["final"]["seed"] == 10_000
    assert (tmp_path / "run" / "checkpoints" / "last").is_dir()
    with pytest.raises(SystemExit):  # the run exists: refused, not overwritten
        lfi.main([*argv, "--out", str(tmp_path / "run"), "--log", str(log)])
