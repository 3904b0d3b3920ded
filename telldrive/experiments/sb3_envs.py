"""The SB3 baselines' vec env: their envs simulated as one batch in the cell's process.

``BatchedDummyVecEnv`` is Stable-Baselines3's ``DummyVecEnv`` (same API, same seeding, same
``terminal_observation`` and ``TimeLimit.truncated`` infos, the same unseeded reset of an env
whose episode ended) whose step first simulates the vehicles of every env together
(``telldrive.driving.batched.presimulate``); each env then only observes, rewards and reports.
The batched simulator gives each env exactly the trajectory it has alone, so an SB3 baseline
collects the same transitions as on ``DummyVecEnv`` over ``simulation: "fast"`` envs
(tests/experiments/test_sb3_envs.py), in less time (bench/results/sb3-batched.md), with one env
or many, and without a process per env.

Imports Stable-Baselines3 (the ``baselines`` extra).
"""

from __future__ import annotations

from typing import Any

from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecEnv

from telldrive.driving import make_env
from telldrive.driving.batched import BatchedUnsupported, presimulate

__all__ = ["BatchedDummyVecEnv", "sb3_simulation", "sb3_vec_env"]


class BatchedDummyVecEnv(DummyVecEnv):
    """``DummyVecEnv`` over envs with ``simulation: "batched"``, stepped as one batch."""

    def step_wait(self) -> Any:
        presimulate(self.envs, [int(a) for a in self.actions])
        return super().step_wait()


def sb3_simulation(scenario: str, env_config: dict[str, Any]) -> str:
    """The simulation an SB3 cell runs on: the env config's own, else ``"batched"`` where the
    batched simulator reproduces the config (checked at the reset that building an env does),
    else ``"fast"`` (the same trajectories, one env at a time)."""
    if "simulation" in env_config:
        return str(env_config["simulation"])
    try:
        make_env(scenario, {**env_config, "simulation": "batched"}).close()
    except BatchedUnsupported:
        return "fast"
    return "batched"


def sb3_vec_env(scenario: str, env_config: dict[str, Any], n_envs: int, seed: int) -> VecEnv:
    """``n_envs`` monitored envs as ``make_vec_env`` makes them (env i first reset with
    ``seed + i``): one batch in this process on the batched simulator (``sb3_simulation``);
    otherwise one ``DummyVecEnv`` env, or a process per env (``SubprocVecEnv``)."""
    if n_envs < 1:
        raise ValueError(f"n_envs must be at least 1, got {n_envs}")
    simulation = sb3_simulation(scenario, env_config)
    config = {**env_config, "simulation": simulation}
    if simulation == "batched":
        cls: type[DummyVecEnv] | type[SubprocVecEnv] = BatchedDummyVecEnv
    else:
        cls = DummyVecEnv if n_envs == 1 else SubprocVecEnv
    return make_vec_env(
        lambda: make_env(scenario, config), n_envs=n_envs, seed=seed, vec_env_cls=cls
    )
