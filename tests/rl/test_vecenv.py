"""The trainer's vector env behaves like gymnasium's AsyncVectorEnv with same-step autoreset."""

from typing import Any

import gymnasium as gym
import numpy as np
import pytest

from telldrive.driving import make_env
from telldrive.rl.trainer import INFO_KEYS, SceneInfo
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
