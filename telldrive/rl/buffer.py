"""Rollout storage and generalized advantage estimation (GAE)."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import torch


def compute_gae(
    rewards: np.ndarray,
    values: np.ndarray,
    dones: np.ndarray,
    last_values: np.ndarray,
    gamma: float,
    lam: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Advantages and returns over a [T, E] rollout.

    ``dones[t]`` marks the end of an episode at step t (terminated or truncated); a time-limit
    truncation is bootstrapped by the caller, who adds ``gamma * V(final_obs)`` to its reward.
    """
    steps = rewards.shape[0]
    adv = np.zeros_like(rewards, dtype=np.float32)
    last = np.zeros(rewards.shape[1:], dtype=np.float32)
    for t in reversed(range(steps)):
        next_value = last_values if t == steps - 1 else values[t + 1]
        not_done = 1.0 - dones[t]
        delta = rewards[t] + gamma * next_value * not_done - values[t]
        last = delta + gamma * lam * not_done * last
        adv[t] = last
    return adv, adv + values


@dataclass
class Rollout:
    obs: np.ndarray  # [T, E, *obs]
    actions: np.ndarray  # [T, E]
    logp: np.ndarray  # [T, E]
    values: np.ndarray  # [T, E]
    rewards: np.ndarray  # [T, E]
    dones: np.ndarray  # [T, E]

    @classmethod
    def empty(cls, steps: int, envs: int, obs_shape: tuple[int, ...]) -> Rollout:
        f = np.float32
        return cls(
            obs=np.zeros((steps, envs, *obs_shape), f),
            actions=np.zeros((steps, envs), np.int64),
            logp=np.zeros((steps, envs), f),
            values=np.zeros((steps, envs), f),
            rewards=np.zeros((steps, envs), f),
            dones=np.zeros((steps, envs), f),
        )


@dataclass
class Batch:
    obs: torch.Tensor
    actions: torch.Tensor
    logp: torch.Tensor
    advantages: torch.Tensor
    returns: torch.Tensor


def minibatches(
    rollout: Rollout,
    advantages: np.ndarray,
    returns: np.ndarray,
    batch_size: int,
    rng: np.random.Generator,
) -> Iterator[Batch]:
    n = rollout.actions.size
    flat = {
        "obs": rollout.obs.reshape(n, -1),
        "actions": rollout.actions.reshape(n),
        "logp": rollout.logp.reshape(n),
        "advantages": advantages.reshape(n),
        "returns": returns.reshape(n),
    }
    order = rng.permutation(n)
    for start in range(0, n, batch_size):
        idx = order[start : start + batch_size]
        yield Batch(**{k: torch.as_tensor(v[idx]) for k, v in flat.items()})


class TeacherBuffer:
    """Teacher-labelled states D_T: observation, teacher probabilities and action (ring buffer)."""

    def __init__(self, capacity: int, obs_dim: int, n_actions: int) -> None:
        self.obs = np.zeros((capacity, obs_dim), np.float32)
        self.probs = np.zeros((capacity, n_actions), np.float32)
        self.actions = np.zeros(capacity, np.int64)
        self.capacity, self.size, self.pos = capacity, 0, 0

    def add(self, obs: np.ndarray, probs: np.ndarray, actions: np.ndarray) -> None:
        for o, p, a in zip(obs, probs, actions, strict=True):
            self.obs[self.pos], self.probs[self.pos], self.actions[self.pos] = o, p, a
            self.pos = (self.pos + 1) % self.capacity
            self.size = min(self.size + 1, self.capacity)

    def sample(self, n: int, rng: np.random.Generator) -> tuple[torch.Tensor, ...]:
        idx = rng.integers(0, self.size, size=min(n, self.size))
        return (
            torch.as_tensor(self.obs[idx]),
            torch.as_tensor(self.probs[idx]),
            torch.as_tensor(self.actions[idx]),
        )

    def state(self) -> dict[str, np.ndarray]:
        """The filled slots in slot order, and the next slot to write (``pos``: once the ring
        has wrapped it is not ``size % capacity``)."""
        return {
            "obs": self.obs[: self.size],
            "probs": self.probs[: self.size],
            "actions": self.actions[: self.size],
            "pos": np.array([self.pos], np.int64),
        }

    def load(self, state: dict[str, np.ndarray]) -> None:
        """``state()`` back; a state saved without ``pos`` (before 2026-12-22) resumes at
        ``size % capacity``, exact while the ring had not wrapped."""
        n = min(len(state["actions"]), self.capacity)
        self.obs[:n], self.probs[:n], self.actions[:n] = (
            state["obs"][:n],
            state["probs"][:n],
            state["actions"][:n],
        )
        pos = state.get("pos")
        self.size = n
        self.pos = int(pos[0]) % self.capacity if pos is not None and n else n % self.capacity
