"""The student: encoders f_S, f_T, teacher heads pi_hat_T, Q_hat_T, attention fusion, PPO heads.

Paper, "Policy Distillation and Fusion": h_S = f_S(s), h_T = f_T(s);
pi_hat_T = softmax(W_p h_T + b_p), Q_hat_T = W_q h_T + b_q; per head
Q = W_Q h_S, K = W_K x, V = W_V x, alpha = softmax(Q K^T / sqrt(d)), h = alpha V + h_S.

With a single key the softmax is identically 1 and the "attention" is a plain projection, so the
keys and values here are the two tokens {h_T, h_S}: alpha is how much the student leans on the
teacher embedding versus its own (logged as ``alpha_teacher``). Heads are concatenated and
projected back to the hidden width.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
from torch import nn

from telldrive.rl.config import Algo, Critic


def mlp(inp: int, hidden: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(inp, hidden), nn.Tanh(), nn.Linear(hidden, hidden), nn.Tanh())


class PolicyOutput(NamedTuple):
    logits: torch.Tensor  # final policy pi_tilde, [B, A]
    value: torch.Tensor  # state value V(s), [B]
    teacher_logits: torch.Tensor | None  # pi_hat_T, [B, A]
    teacher_q: torch.Tensor | None  # Q_hat_T, [B, A]
    alpha_teacher: torch.Tensor | None  # attention weight on h_T, [B]


class FusionAttention(nn.Module):
    def __init__(self, hidden: int, heads: int) -> None:
        super().__init__()
        self.heads, self.d = heads, hidden
        self.w_q = nn.Linear(hidden, hidden * heads, bias=False)
        self.w_k = nn.Linear(hidden, hidden * heads, bias=False)
        self.w_v = nn.Linear(hidden, hidden * heads, bias=False)
        self.w_o = nn.Linear(hidden * heads, hidden)

    def forward(self, h_s: torch.Tensor, h_t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        b = h_s.shape[0]
        tokens = torch.stack([h_t, h_s], dim=1)  # [B, 2, H]
        q = self.w_q(h_s).view(b, self.heads, 1, self.d)
        k = self.w_k(tokens).view(b, 2, self.heads, self.d).transpose(1, 2)
        v = self.w_v(tokens).view(b, 2, self.heads, self.d).transpose(1, 2)
        alpha = torch.softmax(q @ k.transpose(-1, -2) / math.sqrt(self.d), dim=-1)  # [B, h, 1, 2]
        fused = (alpha @ v).reshape(b, self.heads * self.d)
        h = self.w_o(fused) + h_s  # h = alpha V + h_S
        return h, alpha[:, :, 0, 0].mean(dim=1)


class StudentPolicy(nn.Module):
    def __init__(
        self,
        obs_dim: int,
        n_actions: int,
        algo: Algo,
        hidden: int = 128,
        heads: int = 2,
        critic: Critic = "shared",
    ):
        """``critic``: "shared", V(s) is a head on the policy's representation (h, or h_S for
        v-ppo); "separate", V(s) reads an MLP of its own, f_V (Stable-Baselines3's PPO keeps
        separate policy and value layers), so the teacher's KL and distillation terms, which
        shape h, do not shape the value's features."""
        super().__init__()
        if critic not in ("shared", "separate"):
            raise ValueError(f"critic: expected shared or separate, got {critic!r}")
        self.algo, self.obs_dim, self.n_actions = algo, obs_dim, n_actions
        self.f_s = mlp(obs_dim, hidden)
        if algo == "v-ppo":
            self.f_t = None
            self.attention = None
            self.pi_hat_t = self.q_hat_t = None
        else:
            self.f_t = mlp(obs_dim, hidden)
            self.pi_hat_t = nn.Linear(hidden, n_actions)
            self.q_hat_t = nn.Linear(hidden, n_actions)
            self.attention = FusionAttention(hidden, heads)
        self.pi = nn.Linear(hidden, n_actions)
        self.v = nn.Linear(hidden, 1)
        self.f_v: nn.Sequential | None = None
        self._init()
        if critic == "separate":
            # built and drawn last: every other weight starts as a shared critic's does
            self.f_v = mlp(obs_dim, hidden)
            for m in self.f_v:
                if isinstance(m, nn.Linear):
                    nn.init.orthogonal_(m.weight, gain=math.sqrt(2))
                    nn.init.zeros_(m.bias)

    def _init(self) -> None:
        for m in self.modules():
            if isinstance(m, nn.Linear):
                nn.init.orthogonal_(m.weight, gain=math.sqrt(2))
                if m.bias is not None:
                    nn.init.zeros_(m.bias)
        nn.init.orthogonal_(self.pi.weight, gain=0.01)
        nn.init.orthogonal_(self.v.weight, gain=1.0)

    def forward(self, obs: torch.Tensor) -> PolicyOutput:
        x = obs.reshape(obs.shape[0], -1)
        h_s = self.f_s(x)
        if self.f_t is None or self.attention is None:
            h_v = h_s if self.f_v is None else self.f_v(x)
            return PolicyOutput(self.pi(h_s), self.v(h_v).squeeze(-1), None, None, None)
        h_t = self.f_t(x)
        h, alpha = self.attention(h_s, h_t)
        assert self.pi_hat_t is not None and self.q_hat_t is not None
        h_v = h if self.f_v is None else self.f_v(x)
        return PolicyOutput(
            self.pi(h), self.v(h_v).squeeze(-1), self.pi_hat_t(h_t), self.q_hat_t(h_t), alpha
        )
