"""Learning happens: repeated PPO updates on one fixed batch lower its losses and move the
policy toward the actions with positive advantage."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from telldrive.rl.buffer import Rollout
from telldrive.rl.config import TrainConfig
from telldrive.rl.trainer import Trainer


def _fixed_batch(trainer: Trainer, steps: int) -> tuple[Rollout, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(0)
    ro = Rollout.empty(steps, 1, trainer.obs_shape)
    ro.obs[:] = rng.uniform(-1, 1, ro.obs.shape)
    ro.actions[:] = rng.integers(0, 5, (steps, 1))
    with torch.no_grad():
        out = trainer.policy(torch.as_tensor(ro.obs.reshape(steps, -1)))
        logp = torch.log_softmax(out.logits, -1)
        ro.logp[:, 0] = logp.gather(1, torch.as_tensor(ro.actions[:, 0])[:, None])[:, 0].numpy()
        ro.values[:, 0] = out.value.numpy()
    advantages = np.where(ro.actions == 0, 1.0, -0.25).astype(np.float32)
    returns = rng.uniform(-1, 1, (steps, 1)).astype(np.float32)
    return ro, advantages, returns


@pytest.mark.parametrize("algo", ["la-ppo", "v-ppo"])
def test_updates_on_a_fixed_batch_lower_its_losses(algo: str, tmp_path: Path) -> None:
    cfg = TrainConfig(
        scenario="merge", algo=algo, steps=64, num_envs=1, rollout_steps=64, batch_size=64,
        epochs=1, seed=0,
    )  # fmt: skip
    trainer = Trainer(cfg, tmp_path / "run", progress=False)
    ro, adv, returns = _fixed_batch(trainer, 64)
    rng = np.random.default_rng(1)
    first = trainer._update(ro, adv, returns, rng)  # ppo_update on the trainer's parts
    for _ in range(40):
        last = trainer._update(ro, adv, returns, rng)
    assert last["value_loss"] < 0.5 * first["value_loss"], (first, last)
    assert last["pg_loss"] < first["pg_loss"], (first, last)
    with torch.no_grad():
        probs = torch.softmax(trainer.policy(torch.as_tensor(ro.obs.reshape(64, -1))).logits, -1)
    # the advantaged action (0) gained probability where it was taken
    taken = torch.as_tensor(ro.actions[:, 0] == 0)
    assert float(probs[taken, 0].mean()) > float(np.exp(ro.logp[ro.actions == 0]).mean())


def test_a_linear_learning_rate_schedule_reaches_zero_and_stops_the_update(tmp_path: Path) -> None:
    cfg = TrainConfig(
        scenario="merge", algo="v-ppo", steps=64, num_envs=1, rollout_steps=64, batch_size=64,
        epochs=1, seed=0, lr_schedule="linear",
    )  # fmt: skip
    assert cfg.lr(0) == cfg.learning_rate and cfg.lr(32) == cfg.learning_rate / 2
    trainer = Trainer(cfg, tmp_path / "run", progress=False)
    ro, adv, returns = _fixed_batch(trainer, 64)
    rng = np.random.default_rng(1)
    trainer._update(ro, adv, returns, rng)  # at step 0: the full step size
    assert trainer.optimizer.param_groups[0]["lr"] == cfg.learning_rate
    trainer.state.global_step = 64  # the run's end: the schedule is at 0
    before = [p.detach().clone() for p in trainer.policy.parameters()]
    trainer._update(ro, adv, returns, rng)
    assert trainer.optimizer.param_groups[0]["lr"] == 0.0
    after = list(trainer.policy.parameters())
    assert all(torch.equal(a, b) for a, b in zip(before, after, strict=True))


def test_a_wrapped_teacher_buffer_resumes_where_it_would_have_written() -> None:
    """D_T / D_H are rings: after save and load the next label replaces the oldest one, as in
    an uninterrupted run (a checkpoint of a full ring once resumed writing at slot 0)."""
    from telldrive.rl.buffer import TeacherBuffer

    def labels(buf: TeacherBuffer, actions: list[int]) -> None:
        n = len(actions)
        buf.add(np.zeros((n, 2), np.float32), np.full((n, 3), 1 / 3, np.float32), np.array(actions))

    full = TeacherBuffer(3, 2, 3)
    labels(full, [0, 1, 2, 0])  # wrapped: slot 0 rewritten, the next write goes to slot 1
    resumed = TeacherBuffer(3, 2, 3)
    resumed.load({k: v.copy() for k, v in full.state().items()})
    for buf in (full, resumed):
        labels(buf, [2])
    assert resumed.actions.tolist() == full.actions.tolist() == [0, 2, 2]
    assert resumed.size == full.size == 3


def test_target_kl_stops_the_epochs_once_the_policy_has_moved_that_far(tmp_path: Path) -> None:
    """SB3's target_kl: the update stops at the first minibatch whose approx_kl exceeds
    1.5 x target_kl, before its step; unset, all the epochs run."""

    def update(target_kl: float | None) -> tuple[dict[str, float], float]:
        cfg = TrainConfig(
            scenario="merge", algo="v-ppo", steps=64, num_envs=1, rollout_steps=64, batch_size=16,
            epochs=10, seed=0, target_kl=target_kl,
        )  # fmt: skip
        trainer = Trainer(cfg, tmp_path / f"run-{target_kl}", progress=False)
        ro, adv, returns = _fixed_batch(trainer, 64)
        metrics = trainer._update(ro, adv, returns, np.random.default_rng(1))
        with torch.no_grad():
            logits = trainer.policy(torch.as_tensor(ro.obs.reshape(64, -1))).logits
        new = torch.log_softmax(logits, -1).gather(1, torch.as_tensor(ro.actions))[:, 0]
        log_ratio = new - torch.as_tensor(ro.logp[:, 0])
        return metrics, float(((log_ratio.exp() - 1) - log_ratio).mean())

    full, kl_full = update(None)
    assert full["epochs_done"] == 10
    stopped, kl_stopped = update(1e-3)
    assert stopped["epochs_done"] < 10
    assert stopped["approx_kl"] <= 1.5e-3  # the minibatches that stepped were under the bound
    assert kl_stopped < kl_full
    with pytest.raises(ValueError, match="target_kl"):
        TrainConfig(scenario="merge", target_kl=0)


@pytest.mark.parametrize("algo", ["la-ppo", "v-ppo"])
def test_a_separate_critic_has_features_of_its_own_and_leaves_the_policy_as_it_starts(
    algo: str,
) -> None:
    """``critic: separate``: V(s) reads its own MLP, so the value loss no longer shapes the
    policy's encoders; every other weight starts as with the shared critic (same seed)."""
    from telldrive.rl.networks import StudentPolicy

    def build(critic: str) -> StudentPolicy:
        torch.manual_seed(0)
        return StudentPolicy(35, 3, algo, hidden=16, critic=critic)  # type: ignore[arg-type]

    shared, separate = build("shared"), build("separate")
    a, b = shared.state_dict(), separate.state_dict()
    assert {k.split(".")[0] for k in set(b) - set(a)} == {"f_v"}
    assert all(torch.equal(a[k], b[k]) for k in a)
    x = torch.randn(8, 35)
    assert torch.equal(shared(x).logits, separate(x).logits)
    for net, reaches_policy in ((shared, True), (separate, False)):
        net.zero_grad()
        net(x).value.pow(2).mean().backward()
        grad = net.f_s[0].weight.grad
        assert (grad is not None and bool(grad.abs().sum() > 0)) is reaches_policy
    assert separate.f_v is not None
    assert all(
        p.grad is not None and bool(p.grad.abs().sum() > 0) for p in separate.f_v.parameters()
    )


def test_combined_moments_are_those_of_the_samples_together() -> None:
    from telldrive.rl.trainer import combine_moments

    rng = np.random.default_rng(3)
    a, b = rng.normal(2.0, 3.0, 50), rng.normal(-1.0, 0.5, 70)
    n, mean, var = combine_moments((50.0, a.mean(), a.var()), (70.0, b.mean(), b.var()))
    both = np.concatenate([a, b])
    assert n == 120 and np.isclose(mean, both.mean()) and np.isclose(var, both.var())


def test_scale_rewards_divides_by_the_running_std_of_the_discounted_return(
    tmp_path: Path,
) -> None:
    """The first rollout learns from the env's rewards (the statistics start at variance 1);
    each later one from rewards divided by the std of every discounted return seen before it;
    a resumed run goes on with the same statistics and gives the uninterrupted run's numbers."""
    cfg = TrainConfig(
        scenario="merge", algo="v-ppo", steps=96, num_envs=2, rollout_steps=32, batch_size=32,
        epochs=1, seed=0, scale_rewards=True, eval_every=10_000, env_config={"duration": 8},
    )  # fmt: skip

    def train_records(run: Path) -> list[dict]:
        lines = (run / "log.jsonl").read_text().splitlines()
        drop = {"sps", "learn_share"}
        return [
            {k: v for k, v in r.items() if k not in drop}
            for r in map(json.loads, lines)
            if r["type"] == "train"
        ]

    part = Trainer(cfg, tmp_path / "part", progress=False)
    part.train(max_iterations=1)
    first_var = part.state.return_var
    assert part.state.return_count == pytest.approx(32 + 1e-4)  # 2 envs x 16 steps
    resumed = Trainer.resume(tmp_path / "part", progress=False)
    assert (resumed.state.return_count, resumed.state.return_var) == (32 + 1e-4, first_var)
    resumed.train()
    full = Trainer(cfg, tmp_path / "full", progress=False)
    full.train()
    records = train_records(tmp_path / "full")
    assert records == train_records(tmp_path / "part")
    scales = [r["reward_scale"] for r in records]
    assert len(scales) == 3 and scales[0] == pytest.approx(1.0)
    assert scales[1] == pytest.approx(np.sqrt(first_var + 1e-8))
    assert scales[2] != pytest.approx(scales[1])  # the second rollout's returns joined in


def test_return_statistics_restart_the_return_at_each_episode_end(tmp_path: Path) -> None:
    cfg = TrainConfig(scenario="merge", algo="v-ppo", steps=8, num_envs=2, rollout_steps=8,
                      gamma=0.5, scale_rewards=True)  # fmt: skip
    trainer = Trainer(cfg, tmp_path / "run", progress=False)
    rewards = np.array([[1.0, 2.0], [1.0, 2.0], [1.0, 2.0]], np.float32)
    dones = np.array([[0, 1], [0, 0], [1, 0]], np.float32)
    trainer._update_return_stats(rewards, dones)
    # env 0: 1, 1.5, 1.75; env 1: 2 (ends), 2, 3
    seen = np.array([1.0, 1.5, 1.75, 2.0, 2.0, 3.0])
    st = trainer.state
    assert st.return_count == pytest.approx(6 + 1e-4)
    assert st.return_mean == pytest.approx(seen.mean() * 6 / (6 + 1e-4))
    assert st.return_var == pytest.approx(seen.var(), rel=1e-3)
