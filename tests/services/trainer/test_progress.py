"""A run's progress, read from its log.jsonl as the worker writes it."""

from __future__ import annotations

import json
from pathlib import Path

from services.trainer.runs import read_progress


def write_log(out: Path, records: list[dict]) -> None:
    out.mkdir(parents=True, exist_ok=True)
    lines = [json.dumps(r) for r in records]
    (out / "log.jsonl").write_text("\n".join(lines) + '\n{"type": "tra')  # a line being written


def test_best_success_is_the_best_evaluation_or_with_selection_the_best_validation(
    tmp_path: Path,
) -> None:
    evals = [
        {"type": "train", "step": 100, "iteration": 1},
        {"type": "eval", "step": 100, "success_rate": 0.8, "mean_return": 3.0},
        {"type": "train", "step": 200, "iteration": 2},
        {"type": "eval", "step": 200, "success_rate": 0.4, "mean_return": 1.0},
    ]
    write_log(tmp_path / "plain", evals)
    plain = read_progress(tmp_path / "plain", 400)
    assert (plain.best_success, plain.steps_done, plain.fraction) == (0.8, 200, 0.5)
    selects = [
        {"type": "select", "step": 100, "success_rate": 0.6, "episodes": 100},
        {"type": "select", "step": 200, "success_rate": 0.7, "episodes": 100},
    ]
    write_log(tmp_path / "chosen", evals[:2] + selects[:1] + evals[2:] + selects[1:])
    chosen = read_progress(tmp_path / "chosen", 400)
    assert chosen.best_success == 0.7  # the best checkpoint's, chosen on validation episodes
    assert chosen.latest_eval is not None and chosen.latest_eval["success_rate"] == 0.4
