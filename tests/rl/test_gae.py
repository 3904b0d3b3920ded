"""GAE against hand-computed values."""

import numpy as np
import pytest

from telldrive.rl.buffer import compute_gae


def test_gae_two_steps_no_done() -> None:
    # gamma = 0.5, lambda = 0.5; r = [1, 2], V = [0.5, 1.0], V(s_2) = 2
    r = np.array([[1.0], [2.0]], np.float32)
    v = np.array([[0.5], [1.0]], np.float32)
    adv, ret = compute_gae(r, v, np.zeros_like(r), np.array([2.0], np.float32), 0.5, 0.5)
    d1 = 2.0 + 0.5 * 2.0 - 1.0  # 2.0
    d0 = 1.0 + 0.5 * 1.0 - 0.5  # 1.0
    assert adv[1, 0] == pytest.approx(d1)
    assert adv[0, 0] == pytest.approx(d0 + 0.25 * d1)  # 1.5
    assert ret[0, 0] == pytest.approx(adv[0, 0] + 0.5)


def test_gae_does_not_leak_across_episode_end() -> None:
    r = np.array([[1.0], [5.0]], np.float32)
    v = np.array([[0.0], [0.0]], np.float32)
    dones = np.array([[1.0], [0.0]], np.float32)
    adv, _ = compute_gae(r, v, dones, np.array([10.0], np.float32), 0.9, 0.95)
    assert adv[0, 0] == pytest.approx(1.0)  # terminal: no bootstrap, no later rewards
    assert adv[1, 0] == pytest.approx(5.0 + 0.9 * 10.0)


def test_gae_lambda_one_is_discounted_return_minus_value() -> None:
    r = np.ones((3, 2), np.float32)
    v = np.zeros((3, 2), np.float32)
    adv, _ = compute_gae(r, v, np.zeros_like(r), np.zeros(2, np.float32), 0.9, 1.0)
    assert adv[0] == pytest.approx([1 + 0.9 + 0.81] * 2)
