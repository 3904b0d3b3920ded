"""The trainer's vector env behaves like gymnasium's AsyncVectorEnv with same-step autoreset."""

from typing import Any

import gymnasium as gym
import numpy as np
import pytest

from telldrive.driving import make_env
from telldrive.rl.envs import INFO_KEYS, SceneInfo
from telldrive.rl.vecenv import VecEnvError, VectorEnv

CONFIG = {"duration": 4}  # short episodes: several autoresets within a few steps


def make() -> gym.Env:
    return make_env("intersection", CONFIG)


#: highway-env's reset info has ``action=action_space.sample()``, from an unseeded action space.
RANDOM_KEYS = {"action", "_action"}


def same(a: Any, b: Any) -> bool:
    if isinstance(a, dict):
        keys = a.keys() - RANDOM_KEYS
        return isinstance(b, dict) and a.keys() == b.keys() and all(same(a[k], b[k]) for k in keys)
    if isinstance(a, np.ndarray) and a.dtype == object:
        return a.shape == b.shape and all(same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, (tuple, list)):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, np.ndarray):
        return a.dtype == b.dtype and np.array_equal(a, b)
    return bool(a == b)


@pytest.mark.slow
@pytest.mark.parametrize("local", [0, 1])
def test_steps_match_gymnasium_async_vector_env(local: int) -> None:
    mode = gym.vector.AutoresetMode.SAME_STEP
    ref = gym.vector.AsyncVectorEnv([make, make], autoreset_mode=mode, context="fork")
    ours = VectorEnv([make, make], local=local)
    try:
        seeds: list[int | None] = [11, 12]
        ra, rb = ref.reset(seed=seeds), ours.reset(seed=seeds)
        assert same(ra[0], rb[0]) and same(ra[1], rb[1])
        actions = np.random.default_rng(0).integers(0, 3, size=(12, 2))
        ends = 0
        for act in actions:
            a, b = ref.step(act), ours.step(act)
            for x, y in zip(a, b, strict=True):
                assert same(x, y)
            ends += int(np.sum(b[2] | b[3]))
            if np.any(b[2] | b[3]):
                assert "final_obs" in b[4] and "final_info" in b[4]
        assert ends >= 2  # autoreset was exercised
        assert ours.call("spec") == ref.call("spec") != (None, None)
    finally:
        ref.close()
        ours.close()


def test_scene_info_keeps_the_trainer_keys_and_adds_scenes() -> None:
    envs = VectorEnv([lambda: SceneInfo(make()), lambda: SceneInfo(make())], local=1)
    try:
        assert envs.call("set_scenes", False) == (False, False)
        _, info = envs.reset(seed=[1, 2])
        assert set(info) == {k for key in INFO_KEYS for k in (key, f"_{key}")}
        envs.call("set_scenes", True)
        _, _, _, _, info = envs.step(np.array([1, 1]))
        assert "scene" in info and info["_scene"].all()
    finally:
        envs.close()


class Broken(gym.Wrapper):
    def step(self, action: Any) -> Any:
        raise RuntimeError("boom")


def test_worker_error_is_raised_with_its_env_and_close_still_works() -> None:
    envs = VectorEnv([make, lambda: Broken(make())], local=1)
    envs.reset(seed=[1, 2])
    with pytest.raises(VecEnvError, match=r"env 1: RuntimeError\('boom'\)"):
        envs.step(np.array([1, 1]))
    envs.close()
    assert envs.closed


def _record(venv: VectorEnv, steps: int) -> list[Any]:
    out: list[Any] = [venv.reset(seed=3)]
    rng = np.random.default_rng(0)
    for _ in range(steps):
        out.append(venv.step(rng.integers(5, size=venv.num_envs)))
    venv.close()
    return out


@pytest.mark.parametrize("local", [0, 2])
def test_batched_groups_step_like_single_envs(local: int) -> None:
    """Envs simulated in batches (issue 17): here 2 in this process and the rest in workers of 2
    (one batch each) give every env exactly the steps, infos and autoresets it has alone."""

    def batched() -> gym.Env:
        return SceneInfo(make_env("intersection", {**CONFIG, "simulation": "batched"}))

    def fast() -> gym.Env:
        return SceneInfo(make())

    got = _record(VectorEnv([batched] * 5, local=local, group=2, batched=True), 8)
    want = _record(VectorEnv([fast] * 5, local=5), 8)
    assert any(np.any(step[2] | step[3]) for step in got[1:])  # episodes ended and reset
    assert same(got, want)


def test_a_worker_group_below_one_env_is_refused() -> None:
    with pytest.raises(ValueError, match="group: envs per worker must be at least 1, got 0"):
        VectorEnv([make], local=0, group=0)


@pytest.mark.parametrize(
    ("env_config", "layout"),
    [
        ({}, (8, [8], True)),  # the default: 16 envs, batched, half here and half in one worker
        ({"simulation": "batched"}, (8, [8], True)),
        ({"simulation": "fast"}, (1, [1] * 15, False)),  # one env per worker process
    ],
)
def test_the_trainer_batches_its_envs_unless_the_env_config_names_a_simulation(
    env_config: dict[str, str], layout: tuple[int, list[int], bool]
) -> None:
    from telldrive.rl.config import TrainConfig
    from telldrive.rl.envs import make_vector_env

    cfg = TrainConfig(scenario="merge", env_config=env_config)
    assert cfg.num_envs == 16
    venv = make_vector_env(cfg)
    try:
        assert (venv.local, venv._sizes, venv.batched) == layout
        simulation = env_config.get("simulation", "batched")
        assert venv.call("get_wrapper_attr", "config")[0]["simulation"] == simulation
        venv.reset(seed=0)
        obs, *_ = venv.step(np.zeros(16, dtype=int))
        assert obs.shape[0] == 16
    finally:
        venv.close()


def test_the_trainer_refuses_a_config_that_batches_cannot_simulate_naming_the_key() -> None:
    """The default simulation is batched: an env config it does not reproduce is refused when
    the envs are built, with the key named, never simulated as something else."""
    from telldrive.rl.config import TrainConfig
    from telldrive.rl.envs import make_vector_env

    cfg = TrainConfig(scenario="merge", num_envs=2, env_config={"show_trajectories": True})
    with pytest.raises(ValueError, match="show_trajectories must be false"):
        make_vector_env(cfg).close()
