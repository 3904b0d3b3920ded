"""The ray backend on a local Ray instance (``ray.init(num_cpus=2)``): its runs give the local
backend's numbers for the same seed and config, and a killed worker is replaced and its rollout
redone without the run noticing."""

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

ray = pytest.importorskip(
    "ray", reason="Ray is not installed: the ray extra (pip install -e '.[ray]') runs these"
)

from telldrive.cli import app  # noqa: E402
from telldrive.rl import TrainConfig, load_checkpoint  # noqa: E402
from telldrive.rl.envs import make_vector_env  # noqa: E402
from telldrive.rl.ray_backend import RayRollouts  # noqa: E402
from telldrive.rl.rollout import (  # noqa: E402
    RolloutTask,
    TeacherLabeller,
    collect_rollout,
    reset_seeds,
    sampler_seeds,
)
from telldrive.rl.trainer import Trainer  # noqa: E402

#: A local Ray cluster and real rollouts.
pytestmark = pytest.mark.slow

#: Two iterations of 64 steps on two envs; the first is in the teacher phase (10% of the steps).
TINY: dict[str, Any] = {
    "scenario": "intersection",
    "algo": "la-ppo",
    "seed": 5,
    "steps": 128,
    "num_envs": 2,
    "rollout_steps": 64,
    "batch_size": 32,
    "epochs": 2,
    "eval_every": 10**6,
    "eval_episodes": 1,
    "env_config": {"duration": 8},
}
TIMING = {"sps", "learn_share", "decision_ms"}
#: What only a ray run's train records carry.
RAY_ONLY = {"workers_replaced", "ray_overhead_s"}


@pytest.fixture(scope="module", autouse=True)
def local_ray() -> Any:
    # address="local": a fresh instance, whatever `ray start` left on this machine
    ray.init(
        address="local",
        num_cpus=2,
        include_dashboard=False,
        log_to_driver=False,
        logging_level="WARNING",
    )
    yield
    ray.shutdown()


def records(run: Path) -> list[dict[str, Any]]:
    rs = [json.loads(line) for line in (run / "log.jsonl").read_text().splitlines()]
    return [{k: v for k, v in r.items() if k not in TIMING} for r in rs]


def strip_ray(rs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [{k: v for k, v in r.items() if k not in RAY_ONLY} for r in rs]


@pytest.fixture(scope="module")
def local_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[list[dict[str, Any]], Any]:
    out = tmp_path_factory.mktemp("local")
    trainer = Trainer(TrainConfig(**TINY), out, progress=False)
    trainer.train()
    return records(out), trainer.policy.state_dict()


def test_ray_workers_collect_the_local_rollout_with_step_wise_guidance() -> None:
    """Workers label step by step with their own teacher and act on it, as the trainer does."""
    cfg = TrainConfig(**TINY)
    torch.manual_seed(0)
    trainer = Trainer(cfg, Path("/nonexistent"), progress=False)
    envs = range(cfg.num_envs)
    task = RolloutTask(8, reset_seeds(1, 0, envs), sampler_seeds(1, 0, envs), True, 0.7, 0.99)
    local_envs = make_vector_env(cfg)
    try:
        labeller = TeacherLabeller(trainer._teacher, cfg.advice_deadline, trainer._perm)
        local = collect_rollout(trainer.policy, local_envs, task, 5, labeller.column)
    finally:
        local_envs.close()
    rollouts = RayRollouts(cfg, 2, trainer._perm)
    try:
        remote = rollouts.collect(trainer.policy, task)
    finally:
        rollouts.close()
    assert local is not None and remote is not None
    assert remote.advice_mask.all() and remote.teacher_requests == 8 * cfg.num_envs
    for k in ("obs", "actions", "logp", "values", "rewards", "dones"):
        assert np.array_equal(getattr(remote.rollout, k), getattr(local.rollout, k)), k
    assert np.array_equal(remote.teacher_probs, local.teacher_probs)
    assert rollouts.timings.wall_s >= rollouts.timings.worker_s > 0


def test_a_ray_run_gives_the_local_runs_numbers(local_run: Any, tmp_path: Path) -> None:
    """``telldrive train --backend ray --num-workers 2``: two actors of one env each."""
    expected, weights = local_run
    (tmp_path / "env.json").write_text(json.dumps(TINY["env_config"]))
    args = ["train", "--backend", "ray", "--num-workers", "2", "--no-progress"]
    args += ["--out", str(tmp_path / "run"), "--env-config", str(tmp_path / "env.json")]
    for key, value in TINY.items():
        if key != "env_config":
            args += [f"--{key.replace('_', '-')}", str(value)]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    got = records(tmp_path / "run")
    assert [r["workers_replaced"] for r in got if r["type"] == "train"] == [0, 0]
    assert strip_ray(got) == expected
    _, cfg, _, _, _ = load_checkpoint(tmp_path / "run" / "checkpoints" / "last")
    assert cfg == TrainConfig(**TINY)  # the backend is not part of the run's config
    policy, *_ = load_checkpoint(tmp_path / "run" / "checkpoints" / "last")
    for k, v in policy.state_dict().items():
        assert torch.equal(v, weights[k]), k


def test_a_killed_worker_is_replaced_and_its_rollout_redone(
    local_run: Any, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    expected, weights = local_run
    submit = RayRollouts._submit
    killed: list[int] = []

    def submit_then_kill(self: RayRollouts, k: int, weights: Any, task: RolloutTask) -> Any:
        ref = submit(self, k, weights, task)
        if not killed and k == 1 and self.calls == 2:  # mid-rollout of the second iteration
            ray.kill(self.actors[k], no_restart=True)
            killed.append(k)
        return ref

    monkeypatch.setattr(RayRollouts, "_submit", submit_then_kill)
    trainer = Trainer(TrainConfig(**TINY), tmp_path, progress=False, backend="ray", num_workers=2)
    state = trainer.train()
    assert killed == [1]
    assert state.iteration == 2 and state.global_step == 128
    got = records(tmp_path)
    assert [r["workers_replaced"] for r in got if r["type"] == "train"] == [0, 1]
    assert strip_ray(got) == expected  # the redone rollout is the same rollout
    for k, v in trainer.policy.state_dict().items():
        assert torch.equal(v, weights[k]), k


def test_train_cli_checks_the_backend_options() -> None:
    base = ["train", "--scenario", "intersection", "--num-envs", "2", "--no-progress"]
    r = CliRunner().invoke(app, [*base, "--backend", "spark"])
    assert r.exit_code == 2 and "--backend: unknown backend 'spark'" in r.output
    r = CliRunner().invoke(app, [*base, "--backend", "ray", "--num-workers", "3"])
    assert r.exit_code == 2 and "--num-workers must be between 1 and --num-envs (2)" in r.output
