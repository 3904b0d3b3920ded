"""The SB3 baselines on the batched simulator: the same transitions as SB3's DummyVecEnv over
one-by-one envs, and evaluations simulated as one batch giving the same episodes."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv

from telldrive.driving import make_env
from telldrive.experiments.methods import Stop, evaluate, sb3_chooser
from telldrive.experiments.sb3_envs import (
    BatchedDummyVecEnv,
    sb3_simulation,
    sb3_vec_env,
)

SHORT = {"duration": 8}


def _transitions(venv: Any, steps: int, seed: int) -> list[Any]:
    rng = np.random.default_rng(seed)
    out = [venv.reset()]
    for _ in range(steps):
        actions = rng.integers(0, venv.action_space.n, size=venv.num_envs)
        obs, rewards, dones, infos = venv.step(actions)
        ends = [
            (i, info["terminal_observation"], info["TimeLimit.truncated"], info["episode"])
            for i, info in enumerate(infos)
            if dones[i]
        ]
        out.append((obs, rewards, dones, ends))
    venv.close()
    return out


@pytest.mark.parametrize("scenario", ["intersection", "merge", "highway"])
def test_batched_vec_env_collects_dummy_vec_envs_transitions(scenario: str) -> None:
    venv = sb3_vec_env(scenario, SHORT, 3, seed=7)
    assert isinstance(venv, BatchedDummyVecEnv)
    plain = make_vec_env(
        lambda: make_env(scenario, {**SHORT, "simulation": "fast"}),
        n_envs=3,
        seed=7,
        vec_env_cls=DummyVecEnv,
    )
    got, want = _transitions(venv, 30, 1), _transitions(plain, 30, 1)
    assert np.array_equal(got[0], want[0])
    ended = 0
    for (o, r, d, e), (o2, r2, d2, e2) in zip(got[1:], want[1:], strict=True):
        assert np.array_equal(o, o2) and np.array_equal(r, r2) and np.array_equal(d, d2)
        assert len(e) == len(e2)
        for (i, t, trunc, ep), (i2, t2, trunc2, ep2) in zip(e, e2, strict=True):
            assert (i, trunc, ep["r"], ep["l"]) == (i2, trunc2, ep2["r"], ep2["l"])
            assert np.array_equal(t, t2)
        ended += len(e)
    assert ended > 0  # autoresets were compared, not only first episodes


def test_a_config_the_batched_simulator_does_not_reproduce_runs_one_by_one() -> None:
    linear = {"other_vehicles_type": "highway_env.vehicle.behavior.LinearVehicle"}
    assert sb3_simulation("highway", linear) == "fast"
    assert sb3_simulation("highway", {}) == "batched"
    assert sb3_simulation("merge", {"simulation": "stock"}) == "stock"
    venv = sb3_vec_env("highway", linear, 1, seed=0)
    assert type(venv) is DummyVecEnv
    assert venv.get_attr("config")[0]["simulation"] == "fast"
    venv.close()


def test_a_batch_below_one_is_refused_naming_it() -> None:
    with pytest.raises(ValueError, match="n_envs must be at least 1, got 0"):
        sb3_vec_env("merge", {}, 0, seed=0)


@pytest.mark.parametrize("method", ["dqn", "recurrent-ppo"])
def test_an_sb3_evaluation_as_one_batch_gives_the_same_episodes(method: str) -> None:
    import torch
    from sb3_contrib import RecurrentPPO
    from stable_baselines3 import DQN

    from telldrive.evaluation import run_episodes

    venv = sb3_vec_env("merge", SHORT, 1, seed=0)
    if method == "dqn":
        model: Any = DQN("MlpPolicy", venv, seed=0, device="cpu")
    else:
        model = RecurrentPPO("MlpLstmPolicy", venv, seed=0, device="cpu", n_steps=16)
    venv.close()
    # Large random weights: actions that change along an episode, and, for the LSTM, with its
    # history (a state shared between the batch's episodes would change them).
    torch.manual_seed(3)
    with torch.no_grad():
        for p in model.policy.parameters():
            p.normal_(0.0, 1.0)
    recurrent = method == "recurrent-ppo"
    traces: list[list[Any]] = [[], []]
    for k, batch in enumerate([None, 4]):
        chooser = sb3_chooser(model, recurrent)
        sink = traces[k].append
        list(run_episodes("merge", chooser, 6, 123, SHORT, on_episode=sink, batch=batch))
    actions = [[t.actions for t in ts] for ts in traces]
    assert actions[0] == actions[1]
    assert len({a for episode in actions[0] for a in episode}) > 1
    spec = {"scenario": "merge", "env_config": SHORT, "eval": {"seed": 123, "curve_seed": 9}}
    keep = ("success_rate", "crash_rate", "mean_return", "mean_speed", "outcomes")
    one = evaluate(spec, sb3_chooser(model, recurrent), 6, Stop(), method)
    batch = evaluate(spec, sb3_chooser(model, recurrent), 6, Stop(), method, batch=4)
    assert {k: one[k] for k in keep} == {k: batch[k] for k in keep}
