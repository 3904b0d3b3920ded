"""The fast simulation reproduces stock highway-env step for step (issue 3).

For every scenario, the same env class and config run with ``"simulation": "stock"`` (upstream
code) and the default fast classes, with the same seeds (0..19) and the same random actions
for 50 steps each; every vehicle's position, speed, heading, lane and crash flag, the
observation, reward, termination flags and info must agree at every step to 1e-6 (in practice
they are bit-identical, which is asserted too). The batched simulator (``"simulation":
"batched"``) is compared with the same stock runs. The runs go to two worker
processes.
"""

from __future__ import annotations

import copy
import multiprocessing
from concurrent.futures import Future, ProcessPoolExecutor
from typing import Any

import numpy as np
import pytest

from telldrive.driving import make_env
from telldrive.driving.envs import EgoStateObservation
from telldrive.driving.fast import FastKinematicObservation, FastRoad, FastRoadNetwork
from telldrive.driving.fast.check import compare, record

SCENARIOS = ("intersection", "merge", "highway")
SEEDS = 20
STEPS_PER_SEED = 50
TOL = 1e-6


@pytest.fixture(scope="module")
def runs() -> Any:
    # Longest first (stock highway-env is the slow side); spawn: no fork of a threaded parent.
    jobs = [(s, "stock") for s in ("highway", "intersection", "merge")]
    jobs += [(s, "fast") for s in ("highway", "intersection", "merge")]
    jobs += [(s, "batched") for s in ("highway", "intersection", "merge")]
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=2, mp_context=ctx) as pool:
        futures: dict[tuple[str, str], Future[Any]] = {
            job: pool.submit(record, job[0], job[1], SEEDS, STEPS_PER_SEED) for job in jobs
        }
        yield {job: f.result() for job, f in futures.items()}


@pytest.mark.slow
@pytest.mark.parametrize("simulation", ["fast", "batched"])
@pytest.mark.parametrize("scenario", SCENARIOS)
def test_simulation_matches_stock(runs: Any, scenario: str, simulation: str) -> None:
    """``fast`` and the structure-of-arrays simulator (``batched``, issue 17), single env:
    bit-identical to stock."""
    summary = compare(runs[scenario, "stock"], runs[scenario, simulation], tol=TOL)
    assert summary["steps"] == SEEDS * STEPS_PER_SEED
    # Not only within 1e-6: the same floating-point operations give the same bits.
    assert summary["max_state_diff"] == 0.0
    assert summary["max_obs_diff"] == 0.0


def test_fast_is_the_default() -> None:
    env = make_env("intersection", seed=0)
    env.reset()
    unwrapped: Any = env.unwrapped
    assert isinstance(unwrapped.road, FastRoad)
    assert isinstance(unwrapped.road.network, FastRoadNetwork)
    # the Kinematics rows under the ego-state rows (on by default)
    assert isinstance(unwrapped.observation_type, EgoStateObservation)
    assert isinstance(unwrapped.observation_type.kinematics, FastKinematicObservation)
    env.close()


def test_stock_is_upstream() -> None:
    env = make_env("merge", {"simulation": "stock"}, seed=0)
    env.reset()
    unwrapped: Any = env.unwrapped
    assert type(unwrapped.road).__module__ == "highway_env.road.road"
    assert type(unwrapped.road.network).__module__ == "highway_env.road.road"
    assert type(unwrapped.observation_type.kinematics).__module__.startswith("highway_env")
    env.close()


@pytest.mark.slow
def test_short_run_matches_in_process() -> None:
    for scenario in SCENARIOS:
        compare(record(scenario, "stock", 1, 5), record(scenario, "fast", 1, 5), tol=TOL)


def test_unknown_simulation_is_rejected() -> None:
    with pytest.raises(ValueError, match="simulation"):
        make_env("merge", {"simulation": "warp"})


def test_deepcopy_of_a_fast_env_replays_identically() -> None:
    env = make_env("highway", seed=3)
    env.reset()
    for _ in range(2):
        env.step(1)
    twin: Any = copy.deepcopy(env.unwrapped)
    for action in (3, 1, 4):
        obs_a, r_a, *_ = env.unwrapped.step(action)
        obs_b, r_b, *_ = twin.step(action)
        assert np.array_equal(obs_a, obs_b) and r_a == r_b
    env.close()
