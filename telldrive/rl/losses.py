"""The loss terms, in the order of the paper: PPO, KL to the teacher, distillation."""

from __future__ import annotations

from typing import NamedTuple

import torch
import torch.nn.functional as F

TEACHER_FLOOR = 1e-3  # teacher probabilities are floored so that KL(pi_S || pi_T) stays finite


class PolicyLoss(NamedTuple):
    pg_loss: torch.Tensor
    approx_kl: torch.Tensor
    clipfrac: torch.Tensor


def ppo_policy_loss(
    new_logp: torch.Tensor, old_logp: torch.Tensor, advantages: torch.Tensor, clip: float
) -> PolicyLoss:
    """Clipped surrogate objective (to minimize)."""
    log_ratio = new_logp - old_logp
    ratio = log_ratio.exp()
    pg1 = -advantages * ratio
    pg2 = -advantages * torch.clamp(ratio, 1.0 - clip, 1.0 + clip)
    pg_loss = torch.max(pg1, pg2).mean()
    with torch.no_grad():
        approx_kl = ((ratio - 1.0) - log_ratio).mean()
        clipfrac = ((ratio - 1.0).abs() > clip).float().mean()
    return PolicyLoss(pg_loss, approx_kl, clipfrac)


def value_loss(values: torch.Tensor, returns: torch.Tensor) -> torch.Tensor:
    return 0.5 * ((values - returns) ** 2).mean()


def teacher_distribution(probs: torch.Tensor) -> torch.Tensor:
    p = probs.clamp_min(TEACHER_FLOOR)
    return p / p.sum(dim=-1, keepdim=True)


def kl_to_teacher(student_logits: torch.Tensor, teacher_probs: torch.Tensor) -> torch.Tensor:
    """Mean D_KL(pi_S || pi_T) over teacher-labelled states."""
    log_s = F.log_softmax(student_logits, dim=-1)
    log_t = teacher_distribution(teacher_probs).log()
    return (log_s.exp() * (log_s - log_t)).sum(dim=-1).mean()


def distillation_loss(teacher_logits: torch.Tensor, teacher_actions: torch.Tensor) -> torch.Tensor:
    """L_distill = -E[log pi_hat_T(a_T | s)]."""
    return F.cross_entropy(teacher_logits, teacher_actions)


def lagrange_update(multiplier: float, kl: float, sigma: float, lr: float) -> float:
    """Dual ascent on lambda for D_KL <= sigma: it grows while KL > sigma, shrinks below."""
    return max(0.0, multiplier + lr * (kl - sigma))
