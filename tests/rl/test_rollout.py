"""The shared rollout (telldrive.rl.rollout): a pure function of the weights and the task, the
same for any split of the envs across processes; the local backend never imports Ray."""

import os
import subprocess
import sys

import numpy as np
import pytest
import torch

from telldrive.rl.config import TrainConfig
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
from telldrive.rl.trainer import make_vector_env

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
