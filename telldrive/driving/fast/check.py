"""Record a run of a scenario, to compare the fast simulation with stock highway-env.

``record(scenario, mode, ...)`` resets with seeds 0, 1, ..., steps each episode with random
actions from a seeded generator for ``steps_per_seed`` steps (an episode that ends early is
followed by a fresh one with a derived seed, so that every seed contributes its steps), and
returns what happened at every step: every vehicle's position, speed, heading, lane and
crash flag, the observation, reward, termination flags and info. Two records of the same
arguments with ``mode="stock"`` and ``mode="fast"`` must agree (``compare``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

ACTION_SEED = 12345


@dataclass
class Frame:
    seed: int
    step: int
    state: np.ndarray  # (vehicles, 4): x, y, speed, heading
    lanes: list[Any]
    crashed: list[bool]
    obs: np.ndarray
    reward: float | None
    terminated: bool
    truncated: bool
    info: dict[str, Any]


def _frame(
    env: Any,
    seed: int,
    step: int,
    obs: Any,
    reward: Any,
    term: Any,
    trunc: Any,
    info: dict[str, Any],
) -> Frame:
    road = env.unwrapped.road
    state = np.array(
        [[v.position[0], v.position[1], v.speed, v.heading] for v in road.vehicles],
        dtype=np.float64,
    ).reshape(-1, 4)
    return Frame(
        seed=seed,
        step=step,
        state=state,
        lanes=[v.lane_index for v in road.vehicles],
        crashed=[bool(v.crashed) for v in road.vehicles],
        obs=np.array(obs),
        reward=None if reward is None else float(reward),
        terminated=bool(term),
        truncated=bool(trunc),
        info={k: info[k] for k in ("crashed", "success", "speed") if k in info},
    )


def record(
    scenario: str,
    mode: str,
    seeds: int = 20,
    steps_per_seed: int = 50,
    config: dict[str, Any] | None = None,
) -> list[Frame]:
    from telldrive.driving import make_env

    env = make_env(scenario, {**(config or {}), "simulation": mode})
    rng = np.random.default_rng(ACTION_SEED)
    n_actions = int(env.action_space.n)  # type: ignore[attr-defined]
    frames: list[Frame] = []
    try:
        for seed in range(seeds):
            obs, info = env.reset(seed=seed)
            frames.append(_frame(env, seed, 0, obs, None, False, False, info))
            for step in range(1, steps_per_seed + 1):
                obs, reward, term, trunc, info = env.step(int(rng.integers(n_actions)))
                frames.append(_frame(env, seed, step, obs, reward, term, trunc, info))
                if term or trunc:
                    next_seed = 1000 + 100 * seed + step
                    obs, info = env.reset(seed=next_seed)
                    frames.append(_frame(env, next_seed, 0, obs, None, False, False, info))
    finally:
        env.close()
    return frames


def compare(stock: list[Frame], fast: list[Frame], tol: float = 1e-6) -> dict[str, Any]:
    """Raise AssertionError at the first difference; return how far apart the runs were."""
    assert len(stock) == len(fast), f"{len(stock)} vs {len(fast)} frames"
    worst_state = worst_obs = 0.0
    for a, b in zip(stock, fast, strict=True):
        where = f"seed={a.seed} step={a.step}"
        assert (a.seed, a.step) == (b.seed, b.step), f"{where}: runs out of step"
        assert a.state.shape == b.state.shape, f"{where}: {len(a.state)} vs {len(b.state)} vehicles"
        np.testing.assert_allclose(b.state, a.state, rtol=0, atol=tol, err_msg=where)
        assert a.lanes == b.lanes, f"{where}: lanes {a.lanes} vs {b.lanes}"
        assert a.crashed == b.crashed, f"{where}: crashed {a.crashed} vs {b.crashed}"
        assert a.obs.dtype == b.obs.dtype and a.obs.shape == b.obs.shape, where
        np.testing.assert_allclose(b.obs, a.obs, rtol=0, atol=tol, err_msg=where)
        if a.reward is None or b.reward is None:
            assert a.reward is b.reward, where
        else:
            assert abs(a.reward - b.reward) <= tol, f"{where}: reward {a.reward} vs {b.reward}"
        assert (a.terminated, a.truncated) == (b.terminated, b.truncated), where
        assert a.info.keys() == b.info.keys(), where
        for key, value in a.info.items():
            if isinstance(value, float):
                assert abs(value - b.info[key]) <= tol, f"{where}: info {key}"
            else:
                assert value == b.info[key], f"{where}: info {key}"
        if len(a.state):
            worst_state = max(worst_state, float(np.abs(a.state - b.state).max()))
        worst_obs = max(worst_obs, float(np.abs(a.obs - b.obs).max()))
    return {
        "frames": len(stock),
        "steps": sum(1 for f in stock if f.step > 0),
        "episodes": sum(1 for f in stock if f.step == 0),
        "max_state_diff": worst_state,
        "max_obs_diff": worst_obs,
    }
