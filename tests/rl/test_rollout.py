"""The shared rollout (telldrive.rl.rollout): a pure function of the weights and the task, the
same for any split of the envs across processes; the local backend never imports Ray."""

import os
import subprocess
import sys

import numpy as np
import pytest
import torch

from telldrive.rl.config import TrainConfig
from telldrive.rl.envs import make_vector_env
from telldrive.rl.networks import StudentPolicy
from telldrive.rl.ray_backend import split_envs
from telldrive.rl.rollout import (
    ROW_BLOCK,
    RolloutTask,
    collect_rollout,
    forward,
    merge_shards,
    reset_seeds,
    sampler_seeds,
)

CFG = TrainConfig(
    scenario="intersection", algo="la-ppo", num_envs=3, rollout_steps=30, env_config={"duration": 4}
)


def _rows_are_independent(seed: int) -> list[str]:
    """What differs between ``forward`` on a whole batch and on slices of it (empty: nothing)."""
    torch.manual_seed(seed)
    policy = StudentPolicy(18 * 7, 5, "la-ppo", 128, 2)  # the default layout, [18, 7]
    rng = np.random.default_rng(seed)
    problems = []
    for n in (1, 3, ROW_BLOCK, 2 * ROW_BLOCK + 3, 5 * ROW_BLOCK + 1):
        x = rng.standard_normal((n, 18, 7)).astype(np.float32)
        lp, v = forward(policy, x)
        assert np.allclose(np.exp(lp).sum(1), 1.0, atol=1e-5)
        for start, stop in [(0, 1), (n // 3, n // 3 + 1), (n // 2, n), (1, n), (0, n)]:
            if not 0 <= start < stop <= n:
                continue
            lp_part, v_part = forward(policy, x[start:stop], range(start, stop))
            if not np.array_equal(lp_part, lp[start:stop]):
                problems.append(f"log-probs of rows {start}:{stop} of {n}")
            if not np.array_equal(v_part, v[start:stop]):
                problems.append(f"values of rows {start}:{stop} of {n}")
    return problems


def test_forward_rows_do_not_depend_on_the_other_rows() -> None:
    assert _rows_are_independent(0) == []


def test_forward_refuses_an_env_twice() -> None:
    policy = StudentPolicy(18 * 7, 5, "la-ppo", 128, 2)
    with pytest.raises(ValueError, match="env_ids"):
        forward(policy, np.zeros((2, 18, 7), np.float32), [3, 3])


@pytest.mark.slow
@pytest.mark.parametrize("isa", ["SSE4_2", "AVX2", "AVX512"])
def test_forward_rows_are_independent_on_every_kernel_path(isa: str) -> None:
    """MKL picks its kernels by CPU (``MKL_ENABLE_INSTRUCTIONS`` caps the choice; a CPU without
    the ISA falls back) and by shape: on an AVX-512 Xeon a padded whole batch and its slices
    differed in the last bit of a value. Each path, with 1 and 2 threads, must agree with itself."""
    code = (
        "import torch, tests.rl.test_rollout as t\n"
        "for n in (1, 2):\n"
        "    torch.set_num_threads(n)\n"
        "    print(n, t._rows_are_independent(n))\n"
    )
    env = {**os.environ, "MKL_ENABLE_INSTRUCTIONS": isa}
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-2:] == ["1 []", "2 []"], out.stdout


def test_split_envs() -> None:
    assert split_envs(5, 2) == [(0, 3), (3, 5)]
    assert split_envs(4, 4) == [(0, 1), (1, 2), (2, 3), (3, 4)]
    with pytest.raises(ValueError, match="num_workers"):
        split_envs(2, 3)


def _task(guided: bool) -> RolloutTask:
    envs = range(CFG.num_envs)
    return RolloutTask(12, reset_seeds(7, 0, envs), sampler_seeds(7, 0, envs), guided, 0.0, 0.99)


@pytest.mark.slow
@pytest.mark.parametrize("guided", [True, False])
def test_a_rollout_split_across_env_groups_equals_the_whole(guided: bool) -> None:
    torch.manual_seed(1)
    policy = StudentPolicy(18 * 7, 5, "la-ppo", 128, 2)  # the default layout, [18, 7]
    task = _task(guided)
    whole_envs = make_vector_env(CFG, local=CFG.num_envs)
    try:
        whole = collect_rollout(policy, whole_envs, task, 5)
        again = collect_rollout(policy, whole_envs, task, 5)  # the same envs, reset anew
    finally:
        whole_envs.close()
    parts = []
    for start, stop in [(0, 1), (1, 3)]:
        envs = make_vector_env(CFG.model_copy(update={"num_envs": stop - start}), stop - start)
        try:
            parts.append(collect_rollout(policy, envs, task.part(start, stop), 5))
        finally:
            envs.close()
    assert whole is not None and again is not None and all(p is not None for p in parts)
    merged = merge_shards([p for p in parts if p is not None])
    for shard in (again, merged):
        for k in ("obs", "actions", "logp", "values", "rewards", "dones"):
            assert np.array_equal(getattr(shard.rollout, k), getattr(whole.rollout, k)), k
        assert np.array_equal(shard.last_values, whole.last_values)
        assert shard.episodes() == whole.episodes()
        assert shard.scenes == whole.scenes
    assert bool(whole.scenes) == guided
    if guided:
        assert all(s is not None for col in whole.scenes for s in col)


def test_the_local_backend_does_not_import_ray() -> None:
    code = (
        "import sys, telldrive.cli, telldrive.rl.trainer, telldrive.rl.rollout\n"
        "assert 'ray' not in sys.modules, 'ray imported'\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr


class _ValuePolicy(torch.nn.Module):
    """Uniform actions; the value of an observation is 10 x its first feature."""

    def forward(self, x: torch.Tensor) -> object:
        from types import SimpleNamespace

        return SimpleNamespace(logits=torch.zeros(x.shape[0], 5), value=10.0 * x[:, 0])


class _ScriptedEnvs:
    """Two envs with reward 1 at every step and scripted ends: env 0 is truncated (time limit)
    at t=1 with final_obs [0.5]; env 1 is terminated and truncated at once at t=1 (no
    bootstrap) and truncated alone at t=3 with final_obs [2.0]. Observations are [0.1 * t]."""

    def __init__(self) -> None:
        self.t = 0
        self.ends = {
            (1, 0): (False, True, 0.5),
            (1, 1): (True, True, 0.7),
            (3, 1): (False, True, 2.0),
        }

    def call(self, name: str, *args: object) -> None:
        return None

    def reset(self, seed: list[int]) -> tuple[np.ndarray, dict]:
        return np.zeros((2, 1), np.float32), {}

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, ...]:
        term, trunc = np.zeros(2, bool), np.zeros(2, bool)
        final_obs = [None, None]
        for e in range(2):
            if (self.t, e) in self.ends:
                term[e], trunc[e], v = self.ends[(self.t, e)]
                final_obs[e] = np.array([v], np.float32)
        self.t += 1
        info = {
            "final_obs": final_obs,
            "final_info": {"success": np.array([False, True]), "crashed": term.copy()},
        }
        obs = np.full((2, 1), 0.1 * self.t, np.float32)
        return obs, np.ones(2), term, trunc, info


def test_truncations_are_bootstrapped_with_the_value_of_the_final_observation() -> None:
    """r + gamma V(final_obs) at a time-limit end, r alone where the episode also terminated;
    the episode's logged return stays the sum of the env's own rewards."""
    gamma = 0.9
    task = RolloutTask(4, [0, 1], [7, 8], guided=False, guide_prob=0.0, gamma=gamma)
    shard = collect_rollout(_ValuePolicy(), _ScriptedEnvs(), task, 5)
    assert shard is not None
    expected = np.ones((4, 2), np.float32)
    expected[1, 0] = 1 + gamma * 10 * 0.5  # 5.5
    expected[3, 1] = 1 + gamma * 10 * 2.0  # 19.0
    np.testing.assert_allclose(shard.rollout.rewards, expected, rtol=1e-6)
    assert shard.rollout.dones.tolist() == [[False, False], [True, True], [False, False],
                                            [False, True]]  # fmt: skip
    assert shard.ep_return[1, 0] == 2.0 and shard.ep_return[1, 1] == 2.0
    assert shard.ep_return[3, 1] == 2.0
    np.testing.assert_allclose(shard.last_values, [4.0, 4.0], rtol=1e-6)  # V([0.4])


def test_without_timeout_bootstrapping_a_truncation_ends_the_return() -> None:
    """``bootstrap_timeouts=False``: a time-limit end adds nothing, like a termination."""
    from telldrive.rl.config import TrainConfig

    cfg = TrainConfig(scenario="intersection", bootstrap_timeouts=False)
    assert cfg.timeout_gamma == 0.0 and TrainConfig(scenario="intersection").timeout_gamma == 0.99
    task = RolloutTask(4, [0, 1], [7, 8], guided=False, guide_prob=0.0, gamma=cfg.timeout_gamma)
    shard = collect_rollout(_ValuePolicy(), _ScriptedEnvs(), task, 5)
    assert shard is not None
    np.testing.assert_array_equal(shard.rollout.rewards, np.ones((4, 2), np.float32))
    assert shard.rollout.dones[1].tolist() == [True, True] and shard.rollout.dones[3, 1]


def test_scaled_rewards_are_divided_before_the_bootstrap_and_the_raw_ones_are_kept() -> None:
    """``reward_scale`` (``scale_rewards``): r / scale + gamma V(final_obs), the value in its
    own (scaled) units; the raw rewards and the logged returns are the env's."""
    gamma, scale = 0.9, 4.0
    task = RolloutTask(4, [0, 1], [7, 8], False, 0.0, gamma, reward_scale=scale)
    shard = collect_rollout(_ValuePolicy(), _ScriptedEnvs(), task, 5)
    assert shard is not None and shard.raw_rewards is not None
    expected = np.full((4, 2), 1 / scale, np.float32)
    expected[1, 0] = 1 / scale + gamma * 10 * 0.5
    expected[3, 1] = 1 / scale + gamma * 10 * 2.0
    np.testing.assert_allclose(shard.rollout.rewards, expected, rtol=1e-6)
    np.testing.assert_array_equal(shard.raw_rewards, np.ones((4, 2), np.float32))
    assert shard.ep_return[1, 0] == 2.0 and shard.ep_return[3, 1] == 2.0
    halves = [task.part(0, 1), task.part(1, 2)]
    assert all(t.reward_scale == scale for t in halves)


def test_a_scaled_reward_is_clipped_to_ten() -> None:
    task = RolloutTask(4, [0, 1], [7, 8], False, 0.0, 0.0, reward_scale=0.05)  # 1 / 0.05 = 20
    shard = collect_rollout(_ValuePolicy(), _ScriptedEnvs(), task, 5)
    assert shard is not None
    np.testing.assert_array_equal(shard.rollout.rewards, np.full((4, 2), 10.0, np.float32))
