"""Batched evaluation (``run_episodes_batched``) gives ``run_episodes``' episodes."""

from __future__ import annotations

import pytest

from telldrive.evaluation import make_chooser, run_episodes, run_episodes_batched
from telldrive.schemas import SCENARIOS


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_batched_episodes_are_the_episodes_run_one_by_one(scenario: str) -> None:
    short = {"duration": 6} if scenario != "merge" else {}
    rule, _ = make_chooser("rule", 0)
    alone = list(run_episodes(scenario, rule, 4, 700, short))
    together = run_episodes_batched(scenario, rule, 4, 700, short)
    assert len(together) == 4
    for a, b in zip(alone, together, strict=True):
        assert (a.success, a.crashed, a.timed_out, a.steps) == (
            b.success,
            b.crashed,
            b.timed_out,
            b.steps,
        )
        assert a.episode_return == pytest.approx(b.episode_return, abs=1e-9)
        assert a.mean_speed == pytest.approx(b.mean_speed, abs=1e-9)
    assert len({(r.steps, r.episode_return) for r in together}) > 1  # not one episode four times
