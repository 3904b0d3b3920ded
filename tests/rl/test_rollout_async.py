"""The barrier-free rollout gives collect_rollout's numbers bit for bit."""

import numpy as np
import pytest
import torch

from telldrive.rl.config import TrainConfig
from telldrive.rl.networks import StudentPolicy
from telldrive.rl.rollout import RolloutTask, collect_rollout, reset_seeds, sampler_seeds
from telldrive.rl.rollout_async import collect_rollout_async
from telldrive.rl.trainer import make_vector_env

CFG = TrainConfig(
    scenario="intersection", algo="la-ppo", num_envs=3, rollout_steps=30, env_config={"duration": 4}
)


@pytest.mark.parametrize(("guided", "local"), [(False, 1), (True, 0)])
def test_async_rollout_equals_the_lockstep_rollout(guided: bool, local: int) -> None:
    torch.manual_seed(2)
    policy = StudentPolicy(70, 5, "la-ppo", 128, 2)
    envs = range(CFG.num_envs)
    task = RolloutTask(12, reset_seeds(5, 0, envs), sampler_seeds(5, 0, envs), guided, 0.0, 0.99)
    vec = make_vector_env(CFG, local=local)
    try:
        want = collect_rollout(policy, vec, task, 5)
        got = collect_rollout_async(policy, vec, task, 5)
        stopped = collect_rollout_async(policy, vec, task, 5, should_stop=lambda: True)
        assert vec.in_flight == 0
    finally:
        vec.close()
    assert want is not None and got is not None and stopped is None
    for k in ("obs", "actions", "logp", "values", "rewards", "dones"):
        assert np.array_equal(getattr(got.rollout, k), getattr(want.rollout, k)), k
    assert np.array_equal(got.last_values, want.last_values)
    assert got.episodes() == want.episodes() and len(want.episodes()[0]) >= 3
    assert got.scenes == want.scenes and bool(got.scenes) == guided
