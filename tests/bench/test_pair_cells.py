"""bench/pair_cells.py: a row with fewer test episodes is paired with the first episodes of
every seed of each method, and a method tested on other seeds is refused."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

BENCH = Path(__file__).resolve().parents[2] / "bench"


def _cell(root: Path, method: str, seed: int, outcomes: str, test_seed: int = 10_000) -> None:
    d = root / method / f"seed{seed}"
    d.mkdir(parents=True)
    final = {"seed": test_seed, "outcomes": outcomes}
    (d / "result.json").write_text(json.dumps({"final": final, "seed": seed}))


def _run(a: Path, b: Path) -> subprocess.CompletedProcess[str]:
    cmd = [sys.executable, str(BENCH / "pair_cells.py"), "--a", str(a), "--b", str(b)]
    return subprocess.run(cmd, capture_output=True, text=True)


def test_a_short_row_pairs_with_each_seeds_first_episodes(tmp_path: Path) -> None:
    _cell(tmp_path / "llm", "teacher-only", 0, "scsc")
    grid = tmp_path / "grid"
    _cell(grid, "la-ppo", 0, "ssssct")  # only the first 4 episodes count
    _cell(grid, "la-ppo", 1, "sstscc")
    out = _run(tmp_path / "llm" / "teacher-only", grid)
    assert out.returncode == 0, out.stderr
    row = next(x for x in out.stdout.splitlines() if x.startswith("| la-ppo"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[1:3] == ["2", "4 per seed"]
    assert cells[3].startswith("87.5% [") and "(8), 0% / 12%" in cells[3]  # 7 of 8
    assert cells[4].startswith("50.0% [") and "(4), 50% / 0%" in cells[4]
    # seed 0: 0, -1, 0, -1; seed 1: 0, -1, +1, -1: mean -3/8 over 8 pairs
    assert cells[5].startswith("-37.5 [")

    _cell(grid, "dqn", 0, "ssss", test_seed=20_000)
    refused = _run(tmp_path / "llm" / "teacher-only", grid)
    assert refused.returncode == 2 and "not the same episodes" in refused.stderr


def test_two_trained_methods_pair_seed_for_seed(tmp_path: Path) -> None:
    a, b = tmp_path / "a", tmp_path / "b"
    _cell(a, "la-ppo", 0, "ssss")
    _cell(a, "la-ppo", 1, "sscc")
    _cell(b, "la-ppo", 0, "sssc")  # seed 0: 0, 0, 0, +1
    _cell(b, "la-ppo", 1, "cccc")  # seed 1: +1, +1, 0, 0
    _cell(b, "teacher-only", 0, "sscs")  # one cell: against each of a's seeds
    out = _run(a / "la-ppo", b)
    assert out.returncode == 0, out.stderr
    rows = {x.split("|")[1].strip(): x for x in out.stdout.splitlines() if x.startswith("| ")}
    lappo = [c.strip() for c in rows["la-ppo"].strip("|").split("|")]
    assert lappo[1:3] == ["2", "4 per seed"]
    assert lappo[4].startswith("75.0% [") and "(8)" in lappo[4]
    assert lappo[5].startswith("+37.5 [")  # 3 of 8 pairs won, none lost
    teacher = [c.strip() for c in rows["teacher-only"].strip("|").split("|")]
    assert teacher[1] == "1" and "(4)" in teacher[3]
    # seed 0 against sscs: 0, 0, +1, 0; seed 1: 0, 0, 0, -1: mean 0
    assert teacher[5].startswith("+0.0 [")

    _cell(b, "v-ppo", 0, "ssss")
    _cell(b, "v-ppo", 1, "ssss")
    _cell(b, "v-ppo", 2, "ssss")
    refused = _run(a / "la-ppo", b)
    assert refused.returncode == 2 and "seed for seed needs as many" in refused.stderr
