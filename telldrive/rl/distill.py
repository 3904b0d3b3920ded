"""Distillation on its own: fit the teacher-approximation head pi_hat_T to teacher labels.

This is the supervised half of LA-PPO, isolated so that it can be measured: collect states
where the rule teacher drives (with a share of random actions, so that the states also cover
its mistakes' consequences), label each with the teacher's advice, train f_T and pi_hat_T with
the trainer's own loss (``losses.distillation_loss``), and measure agreement with the teacher
on held-out episodes (other seeds, the teacher driving without noise).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from telldrive.driving import action_index, action_names, make_env, scene_from_env
from telldrive.rl import losses
from telldrive.rl.networks import StudentPolicy
from telldrive.schemas import ACTIONS
from telldrive.teachers import RuleTeacher


@dataclass(frozen=True)
class Labelled:
    obs: np.ndarray  # [N, obs_dim] float32
    actions: np.ndarray  # [N] teacher's action, env index
    probs: np.ndarray  # [N, A] teacher's probabilities, env order

    def __len__(self) -> int:
        return int(self.actions.size)

    def majority_share(self) -> float:
        """Agreement of always answering the most frequent label: the floor to beat."""
        return float(np.bincount(self.actions).max() / max(len(self), 1))


def save(path: Path, train: Labelled, test: Labelled, meta: dict[str, Any]) -> None:
    """A recorded dataset (npz): observations as float16 (values in [-1, 1]), labels, meta."""
    np.savez_compressed(
        path,
        train_obs=train.obs.astype(np.float16),
        train_actions=train.actions.astype(np.int8),
        test_obs=test.obs.astype(np.float16),
        test_actions=test.actions.astype(np.int8),
        meta=np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8),
    )


def load(path: Path) -> tuple[Labelled, Labelled, dict[str, Any]]:
    """(train, test, meta) of a dataset written by ``save`` (no pickles: ``allow_pickle=False``)."""
    with np.load(path, allow_pickle=False) as z:
        meta = json.loads(z["meta"].tobytes())
        parts = []
        for k in ("train", "test"):
            obs = z[f"{k}_obs"].astype(np.float32)
            actions = z[f"{k}_actions"].astype(np.int64)
            parts.append(Labelled(obs, actions, np.zeros((actions.size, 0), np.float32)))
    return parts[0], parts[1], meta


def collect(
    scenario: str,
    episodes: int,
    seed: int,
    epsilon: float = 0.0,
    max_states: int | None = None,
    env_config: dict[str, Any] | None = None,
) -> Labelled:
    """Teacher-labelled states from ``episodes`` episodes (seeds seed, seed+1, ...).

    ``env_config``: env overrides, e.g. ``{"ego_state": True}`` for the ego-state rows.
    """
    env = make_env(scenario, env_config or {})
    teacher = RuleTeacher()
    perm = [ACTIONS.index(n) for n in action_names(env)]
    rng = np.random.default_rng(seed)
    obs_rows: list[np.ndarray] = []
    acts: list[int] = []
    probs: list[np.ndarray] = []
    try:
        for k in range(episodes):
            obs, _ = env.reset(seed=seed + k)
            done = False
            while not done and (max_states is None or len(acts) < max_states):
                advice = teacher.advise_one(scene_from_env(env))
                a = action_index(env, advice.action)
                obs_rows.append(np.asarray(obs, np.float32).reshape(-1))
                acts.append(a)
                probs.append(np.asarray(advice.probability_vector(), np.float32)[perm])
                act = int(rng.integers(len(perm))) if rng.uniform() < epsilon else a
                obs, _, terminated, truncated, _ = env.step(act)
                done = bool(terminated or truncated)
    finally:
        env.close()
    return Labelled(np.stack(obs_rows), np.asarray(acts, np.int64), np.stack(probs))


def fit(
    data: Labelled,
    epochs: int = 60,
    lr: float = 1e-3,
    batch_size: int = 128,
    weight_decay: float = 1e-4,
    seed: int = 0,
    n_actions: int = len(ACTIONS),
) -> StudentPolicy:
    """A fresh policy whose pi_hat_T is trained on ``data`` alone (distillation loss only)."""
    torch.manual_seed(seed)
    policy = StudentPolicy(data.obs.shape[1], n_actions, "la-ppo")
    assert policy.f_t is not None and policy.pi_hat_t is not None
    params = list(policy.f_t.parameters()) + list(policy.pi_hat_t.parameters())
    opt = torch.optim.AdamW(params, lr=lr, weight_decay=weight_decay)
    x, y = torch.as_tensor(data.obs), torch.as_tensor(data.actions)
    gen = torch.Generator().manual_seed(seed)
    for _ in range(epochs):
        order = torch.randperm(len(y), generator=gen)
        for start in range(0, len(y), batch_size):
            idx = order[start : start + batch_size]
            out = policy(x[idx])
            assert out.teacher_logits is not None
            loss = losses.distillation_loss(out.teacher_logits, y[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
    return policy


def agreement(policy: StudentPolicy, data: Labelled) -> float:
    """Share of states where argmax pi_hat_T is the teacher's action."""
    with torch.no_grad():
        out = policy(torch.as_tensor(data.obs))
    assert out.teacher_logits is not None
    return float((out.teacher_logits.argmax(-1).numpy() == data.actions).mean())
