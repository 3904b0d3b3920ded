"""Inference engines for the student policy: the ``Engine`` protocol and the reference engine.

``TorchEngine`` is the readable reference: the policy network itself, eager PyTorch under
``inference_mode``. The default, ``numpy``, is the speed layer's compiled engine
(services/student/fast/engine.py), tested equal to this one. An engine is not thread-safe: the
service calls it from its event loop only (a reload builds and checks a *new* engine in a worker
thread)."""

from __future__ import annotations

import math
from typing import NamedTuple, Protocol

import numpy as np
import torch

from telldrive.rl.networks import StudentPolicy


class Forward(NamedTuple):
    logits: np.ndarray  # [B, A] float32
    value: np.ndarray  # [B] float32


class Decision(NamedTuple):  # a tuple: cheaper to make than a frozen dataclass
    """One answered observation: the action taken, the policy's probabilities, the value."""

    action: int
    probabilities: list[float]  # [A], float64 arithmetic
    value: float


class Engine(Protocol):
    name: str
    n_actions: int

    def values(self) -> list[float]:
        """Logits then value for the observation in ``self.input`` (write it there first).

        Non-finite if the observation is (an entry past float32)."""
        ...

    def one(self) -> Forward:
        """``values()`` as arrays [1, A] and [1]."""
        ...

    def batch(self, obs: np.ndarray) -> Forward:
        """[B, *shape] observations; fresh arrays."""
        ...

    @property
    def input(self) -> np.ndarray:
        """The preallocated [1, *shape] float32 input buffer of ``values`` / ``one``."""
        ...


class TorchEngine:
    """Eager PyTorch under ``inference_mode`` (one thread is set by the service)."""

    name = "torch"

    def __init__(self, policy: StudentPolicy, shape: tuple[int, ...]) -> None:
        self.policy = policy.eval()
        for p in self.policy.parameters():
            p.requires_grad_(False)
        self.n_actions = policy.n_actions
        self._input = np.zeros((1, *shape), dtype=np.float32)
        self._tensor = torch.from_numpy(self._input)  # shares memory with the buffer

    @property
    def input(self) -> np.ndarray:
        return self._input

    def _run(self, x: torch.Tensor) -> Forward:
        with torch.inference_mode():
            out = self.policy(x)
        return Forward(out.logits.numpy(), out.value.numpy())

    def values(self) -> list[float]:
        if not np.isfinite(self._input).all():  # tanh would hide an infinite input
            return [math.nan] * (self.n_actions + 1)
        out = self.one()
        values: list[float] = [*out.logits[0].tolist(), float(out.value[0])]
        return values

    def one(self) -> Forward:
        return self._run(self._tensor)

    def batch(self, obs: np.ndarray) -> Forward:
        return self._run(torch.from_numpy(np.ascontiguousarray(obs, dtype=np.float32)))


def softmax(logits: np.ndarray) -> np.ndarray:
    """Probabilities in float64 along the last axis (one row: a cheaper path)."""
    z = logits.astype(np.float64)
    if z.ndim == 1:
        z -= z.max()
        np.exp(z, out=z)
        z /= z.sum()
        return z
    z -= z.max(axis=-1, keepdims=True)
    np.exp(z, out=z)
    z /= z.sum(axis=-1, keepdims=True)
    return z
