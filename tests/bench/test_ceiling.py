"""bench/ceiling.py: the perfect-foresight search finds plans that really drive the episode,
and the model-predictive driver drives an episode that speeding up throughout crashes."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from typing import Any

from tests.teachers.test_hindsight import _outcome

BENCH = Path(__file__).resolve().parents[2] / "bench"


def _ceiling() -> Any:
    sys.path.insert(0, str(BENCH))  # the script imports its neighbour _report
    try:
        spec = importlib.util.spec_from_file_location("bench_ceiling", BENCH / "ceiling.py")
        assert spec is not None and spec.loader is not None
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        return module
    finally:
        sys.path.remove(str(BENCH))


def test_the_plan_found_by_the_search_arrives_when_replayed_on_a_fresh_env() -> None:
    ceiling = _ceiling()
    # seed 1000: speeding up throughout crashes, so the plan must wait somewhere
    assert not _outcome(1000, ["speed_up"] * 20)["success"]
    found = ceiling.ceiling("intersection", 1000, 400, 3, {})
    assert found["solved"] and "slow_down" in found["plan"]
    assert _outcome(1000, found["plan"]) == {"success": True, "crashed": False}


def test_an_exhausted_search_reports_no_plan_and_stays_in_budget() -> None:
    ceiling = _ceiling()
    found = ceiling.ceiling("intersection", 1000, 400, 0, {})  # speed_up only: it crashes
    assert not found["solved"] and found["exhausted"] and found["plan"] is None
    assert found["nodes"] <= 400


def test_the_model_predictive_driver_waits_where_speeding_up_crashes() -> None:
    ceiling = _ceiling()
    driven = ceiling.lookahead("intersection", 1000, 200, 3, 4, {})
    assert driven["success"] and not driven["crashed"] and driven["nodes"] > 0


def test_the_scene_model_keeps_what_a_scene_shows_and_assumes_the_rest() -> None:
    from telldrive.driving import make_env
    from telldrive.driving.vehicles import PROFILES

    ceiling = _ceiling()
    env = make_env("intersection", {"simulation": "fast"})
    env.reset(seed=1000)
    base = env.unwrapped
    before = [(v.position.copy(), v.speed, v.lane_index) for v in base.road.vehicles]
    ceiling.scene_model(base)
    mean = base.road.traffic.mean_speed
    for v, (position, speed, lane) in zip(base.road.vehicles, before, strict=True):
        assert (v.position == position).all() and v.speed == speed and v.lane_index == lane
        if v is base.vehicle:
            continue
        assert not getattr(v, "is_yielding", False) and v.DELTA == 4.0
        if not v.abnormal:
            assert v.target_speed == max(mean * PROFILES[v.profile].speed_factor, 1.0)
    env.close()
