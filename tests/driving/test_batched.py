"""The batched simulator (``simulation: "batched"``, issue 17).

Against stock highway-env, over 20 seeds x 50 steps per scenario, in
``test_fast_equivalence.py`` (it records the stock runs once for both). Here: env i of a batch
follows exactly the trajectory it follows alone, the vector env's same-step autoreset, rendering,
and the errors for what the batched path does not simulate.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from telldrive.driving import make_env
from telldrive.driving.batched import BatchedUnsupported
from telldrive.driving.vector import BatchedVectorEnv
from telldrive.rl.vecenv import VectorEnv

SUPPORTED = ("intersection", "merge", "highway")


def _states(envs: list[Any]) -> list[np.ndarray]:
    return [
        np.array(
            [[*v.position, v.speed, v.heading, float(v.crashed)] for v in e.unwrapped.road.vehicles]
        )
        for e in envs
    ]


def _run(vec: Any, envs: list[Any], steps: int, seed: int) -> list[Any]:
    obs, _ = vec.reset(seed=seed)
    rng = np.random.default_rng(seed)
    out: list[Any] = [obs]
    for _ in range(steps):
        obs, reward, term, trunc, info = vec.step(rng.integers(5, size=vec.num_envs))
        finals = [
            info["final_obs"][i] if info.get("_final_obs", np.zeros(vec.num_envs))[i] else None
            for i in range(vec.num_envs)
        ]
        out.append((obs, reward, term, trunc, finals, _states(envs)))
    return out


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return bool(np.array_equal(a, b))  # bit for bit: the same operations on the same values
    if isinstance(a, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    return bool(a == b)


@pytest.mark.parametrize("scenario", SUPPORTED)
def test_env_i_of_a_batch_is_env_i_alone(scenario: str) -> None:
    """A batch of 3 (episodes ending and resetting within the batch) against the same 3 envs
    stepped one by one on the fast path: every observation, reward, flag, final observation and
    vehicle state is equal."""
    n, steps = 3, 40
    short = {"duration": 8}
    batch = BatchedVectorEnv([lambda: make_env(scenario, {"simulation": "batched", **short})] * n)
    alone = VectorEnv([lambda: make_env(scenario, short)] * n, local=n)
    try:
        got = _run(batch, batch.envs, steps, seed=7)
        want = _run(alone, alone._envs, steps, seed=7)
    finally:
        batch.close()
        alone.close()
    resets = sum(int(np.any(step[2] | step[3])) for step in got[1:])
    assert resets >= 1  # the autoreset path ran
    for k, (g, w) in enumerate(zip(got, want, strict=True)):
        assert _same(g, w), f"step {k} differs"


def test_batched_single_env_matches_stock_briefly() -> None:
    from telldrive.driving.fast.check import compare, record

    for scenario in SUPPORTED:
        summary = compare(record(scenario, "stock", 1, 6), record(scenario, "batched", 1, 6))
        assert summary["max_state_diff"] == 0.0 and summary["max_obs_diff"] == 0.0


def test_a_reset_whose_warm_up_starts_on_an_empty_road() -> None:
    """The intersection's reset warm-up runs on the batched simulator; with no vehicle spawned
    before it (initial_vehicle_count 1: the spawns come after) it is upstream's empty road,
    then the same episode as stock."""
    config = {"initial_vehicle_count": 1, "duration": 6}
    got, want = [], []
    for mode, out in (("batched", got), ("stock", want)):
        env = make_env("intersection", {**config, "simulation": mode})
        obs, _ = env.reset(seed=5)
        out.append(obs)
        for _ in range(4):
            out.append(env.step(1)[:4])
            out.append(_states([env]))
        env.close()
    assert _same(got, want)


def test_rendering_is_the_same_picture() -> None:
    frames: list[Any] = []
    for mode in ("fast", "batched"):
        env = make_env("merge", {"simulation": mode}, seed=3, render_mode="rgb_array")
        env.reset()
        for _ in range(3):
            env.step(1)
        frames.append(env.render())
        env.close()
    assert frames[0] is not None and frames[0].ndim == 3
    assert np.array_equal(frames[0], frames[1])


def test_a_batch_below_one_env_is_refused() -> None:
    with pytest.raises(ValueError, match="batch size of at least 1, got 0"):
        BatchedVectorEnv([])


def test_a_batch_needs_the_batched_simulation() -> None:
    with pytest.raises(BatchedUnsupported, match="simulation 'batched'"):
        BatchedVectorEnv([lambda: make_env("merge")])


def test_unsupported_drivers_are_refused_naming_the_key() -> None:
    config = {
        "simulation": "batched",
        "other_vehicles_type": "highway_env.vehicle.behavior.LinearVehicle",
    }
    with pytest.raises(BatchedUnsupported, match=r"LinearVehicle.*other_vehicles_type"):
        make_env("highway", config).reset(seed=0)


def test_trajectory_history_is_refused() -> None:
    with pytest.raises(BatchedUnsupported, match="show_trajectories"):
        make_env("merge", {"simulation": "batched", "show_trajectories": True}).reset(seed=0)


def test_a_step_that_starts_mid_policy_step_is_refused() -> None:
    env = make_env("merge", {"simulation": "batched"}, seed=0)
    env.reset()
    env.unwrapped.steps += 1  # as if simulation_frequency had changed mid-episode
    with pytest.raises(BatchedUnsupported, match="not a multiple of 15"):
        env.step(1)
