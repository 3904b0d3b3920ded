"""bench/paper_rank.py: a reduced grid's ranking is checked pair by pair against the full
grid's, counting only the pairs the full grid separates; grids tested on other episodes are
refused."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

BENCH = Path(__file__).resolve().parents[2] / "bench"


def _cell(
    root: Path, method: str, seed: int, outcomes: str, test_seed: int = 10_000, heldout: bool = True
) -> None:
    d = root / "cells" / "merge" / method / f"seed{seed}"
    d.mkdir(parents=True)
    final = {"seed": test_seed, "outcomes": outcomes}
    result: dict[str, object] = {"final": final, "seed": seed, "method": method}
    if heldout:  # the same outcomes on held-out traffic
        result["heldout"] = final
    (d / "result.json").write_text(json.dumps(result))


def _run(quick: Path, full: Path, *extra: str) -> subprocess.CompletedProcess[str]:
    cmd = [sys.executable, str(BENCH / "paper_rank.py"), "--quick", str(quick), "--full", str(full)]
    return subprocess.run([*cmd, *extra], capture_output=True, text=True)


def _row(out: str, pair: str) -> list[str]:
    row = next(x for x in out.splitlines() if x.startswith(f"| {pair} |"))
    return [c.strip() for c in row.strip("|").split("|")]


def test_pairs_the_full_grid_separates_are_counted_and_checked(tmp_path: Path) -> None:
    full, quick = tmp_path / "full", tmp_path / "quick"
    n = 40
    for seed in (0, 1):  # la-ppo far above dqn; a2c level with dqn
        _cell(full, "la-ppo", seed, "s" * n)
        _cell(full, "dqn", seed, "s" * (n // 2) + "c" * (n // 2))
        _cell(full, "a2c", seed, "c" * (n // 2) + "s" * (n // 2))
    _cell(full, "teacher-only", 0, "s" * n)  # one cell, paired with each seed
    _cell(quick, "la-ppo", 0, "s" * (n // 2) + "c" * (n // 2))
    _cell(quick, "dqn", 0, "s" * (n // 4) + "c" * (3 * n // 4), heldout=False)
    _cell(quick, "a2c", 0, "s" * n)
    _cell(quick, "teacher-only", 0, "s" * n)

    out = _run(quick, full)
    assert out.returncode == 0, out.stderr
    la_dqn = _row(out.stdout, "la-ppo - dqn")
    assert la_dqn[1].startswith("+50.0 [") and la_dqn[1].endswith("above")
    assert la_dqn[2].startswith("+25.0 [") and la_dqn[3] == "same"
    # methods in the full grid's order (ties alphabetical): la-ppo, teacher-only, a2c, dqn.
    # The full grid cannot tell a2c from dqn (+0 over 80 pairs): listed, not counted
    assert "not counted" in _row(out.stdout, "a2c - dqn")[3]
    # la-ppo above a2c in the full grid, below it in the reduced one
    assert _row(out.stdout, "la-ppo - a2c")[3] == "**reversed**"
    # the teacher above a2c in the full grid, level with it in the reduced one
    assert _row(out.stdout, "teacher-only - a2c")[3] == "**tied in the reduced grid**"
    teacher_dqn = _row(out.stdout, "teacher-only - dqn")
    assert teacher_dqn[1].startswith("+50.0 [") and teacher_dqn[2].startswith("+75.0 [")
    assert teacher_dqn[3] == "same"
    # teacher-only and la-ppo tie in the full grid (both all successes)
    assert "not counted" in _row(out.stdout, "la-ppo - teacher-only")[3]
    assert (
        "merge: ranked the same way: 2 of 4 pairs the full grid separates (2 of them "
        "significantly in the reduced grid too; 1 significantly reversed)." in out.stdout
    )
    assert _run(quick, full, "--strict").returncode == 1

    # held-out traffic: the reduced grid's dqn has no held-out test, so its two separated pairs
    # are set apart instead of counted
    held = _run(quick, full, "--key", "heldout")
    assert held.returncode == 0, held.stderr
    assert _row(held.stdout, "la-ppo - dqn")[3] == "**missing in the reduced grid**"
    assert "merge: ranked the same way: 0 of 2 pairs" in held.stdout
    assert "2 more it separates have no reduced-grid result" in held.stdout

    other = tmp_path / "other"
    _cell(other, "la-ppo", 0, "s" * n, test_seed=20_000)
    refused = _run(other, full)
    assert refused.returncode == 2 and "different episodes" in refused.stderr
    missing = _run(tmp_path / "none", full)
    assert missing.returncode == 2 and "--quick" in missing.stderr
