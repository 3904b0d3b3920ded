"""Each loss term, the Lagrange multiplier and the network variants."""

import math

import pytest
import torch

from telldrive.rl import losses
from telldrive.rl.config import TrainConfig
from telldrive.rl.networks import StudentPolicy


def test_ppo_loss_clips_the_ratio() -> None:
    old = torch.zeros(2)
    new = torch.log(torch.tensor([2.0, 0.5]))
    adv = torch.tensor([1.0, -1.0])
    out = losses.ppo_policy_loss(new, old, adv, clip=0.2)
    # max(-A r, -A clip(r)): sample 1 -> max(-2, -1.2) = -1.2; sample 2 -> max(0.5, 0.8) = 0.8
    assert out.pg_loss.item() == pytest.approx((-1.2 + 0.8) / 2)
    assert out.clipfrac.item() == 1.0
    assert out.approx_kl.item() > 0


def test_value_loss() -> None:
    assert losses.value_loss(torch.tensor([1.0, 3.0]), torch.tensor([0.0, 0.0])).item() == 2.5


def test_kl_to_teacher_is_zero_when_equal_and_positive_otherwise() -> None:
    p = torch.tensor([[0.7, 0.2, 0.1]])
    assert losses.kl_to_teacher(p.log(), p).item() == pytest.approx(0.0, abs=1e-6)
    q = torch.tensor([[0.1, 0.2, 0.7]])
    expected = float((p * (p / q).log()).sum())
    assert losses.kl_to_teacher(p.log(), q).item() == pytest.approx(expected, rel=1e-4)


def test_kl_stays_finite_for_a_deterministic_teacher() -> None:
    kl = losses.kl_to_teacher(torch.zeros(1, 5), torch.tensor([[1.0, 0, 0, 0, 0]]))
    assert math.isfinite(kl.item())


def test_distillation_is_negative_log_likelihood() -> None:
    logits = torch.log(torch.tensor([[0.25, 0.75]]))
    assert losses.distillation_loss(logits, torch.tensor([1])).item() == pytest.approx(
        -math.log(0.75)
    )


def test_multiplier_rises_while_kl_exceeds_sigma_and_falls_below() -> None:
    lam = 1.0
    for _ in range(3):
        lam = losses.lagrange_update(lam, kl=0.5, sigma=0.1, lr=0.1)
    assert lam == pytest.approx(1.12)
    falling = [lam := losses.lagrange_update(lam, kl=0.0, sigma=0.1, lr=0.1) for _ in range(200)]
    assert falling[0] < 1.12
    assert lam == 0.0  # never negative


def test_sigma_is_small_while_the_teacher_guides_then_widens() -> None:
    cfg = TrainConfig(scenario="intersection", steps=1000, sigma_start=0.05, sigma_end=1.0)
    assert cfg.teacher_steps == 100
    assert cfg.sigma(50) == cfg.sigma(100) == 0.05
    assert 0.05 < cfg.sigma(300) < 1.0
    assert cfg.sigma(500) == pytest.approx(1.0) and cfg.sigma(900) == pytest.approx(1.0)
    assert cfg.clip(0) == 0.2 and cfg.clip(500) == pytest.approx(0.1)


@pytest.mark.parametrize("algo", ["la-ppo", "a-ppo", "v-ppo"])
def test_network_variants(algo: str) -> None:
    net = StudentPolicy(70, 5, algo)  # type: ignore[arg-type]
    torch.manual_seed(0)
    out = net(torch.randn(4, 10, 7))
    assert out.logits.shape == (4, 5) and out.value.shape == (4,)
    if algo == "v-ppo":
        assert out.teacher_logits is None and out.alpha_teacher is None
    else:
        assert out.teacher_logits is not None and out.teacher_q is not None
        assert out.alpha_teacher is not None and out.alpha_teacher.shape == (4,)
        # the fusion weight is the attention's: it depends on the state
        assert float(out.alpha_teacher.detach().std()) > 0


def test_bad_train_config_is_rejected() -> None:
    with pytest.raises(ValueError, match="teacher"):
        TrainConfig(scenario="merge", algo="la-ppo", teacher="oracle")
    with pytest.raises(ValueError):
        TrainConfig(scenario="merge", steps=0)
    with pytest.raises(ValueError):
        TrainConfig(scenario="merge", algo="q-learning")  # type: ignore[arg-type]
