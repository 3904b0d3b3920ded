"""Distillation: pi_hat_T trained on rule-teacher labels alone agrees with the teacher.

The labelled states are recorded in tests/data/distill-intersection.npz, written by

    python bench/distillation.py --scenario intersection --train-episodes 200,400,800 \
        --test-episodes 100 --env-config '{"ego_state": true}' \
        --save tests/data/distill-intersection.npz

since collecting ~10 000 of them takes minutes. The first test re-collects the first episode of each
split with the current code, so the recording cannot drift from the env, the observation or the
teacher without failing here.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from telldrive.rl import distill

DATA = Path(__file__).parents[1] / "data" / "distill-intersection.npz"


@pytest.fixture(scope="module")
def recorded() -> tuple[distill.Labelled, distill.Labelled, dict]:
    torch.set_num_threads(1)  # a small MLP: more threads only contend (as in the trainer)
    return distill.load(DATA)


def test_the_recording_is_what_the_code_collects_now(recorded: tuple) -> None:
    train, test, meta = recorded
    assert meta["env_config"] == {"ego_state": True}
    for split, data in (("train", train), ("test", test)):
        spec = meta[split]
        first = distill.collect(
            meta["scenario"], 1, spec["seed"], spec["epsilon"], env_config=meta["env_config"]
        )
        n = len(first)
        assert n > 5
        assert np.array_equal(first.actions, data.actions[:n]), split
        assert np.array_equal(first.obs.astype(np.float16).astype(np.float32), data.obs[:n])


@pytest.mark.slow
def test_pi_hat_t_agrees_with_the_teacher_on_90_percent_of_held_out_scenes(
    recorded: tuple,
) -> None:
    train, test, _ = recorded
    # held-out: other seeds (100000..) and the teacher driving without noise
    assert len(train) > 5000 and len(test) > 1000
    policy = distill.fit(train, epochs=60)
    held_out = distill.agreement(policy, test)
    assert held_out >= 0.90, held_out
    assert held_out > test.majority_share() + 0.05  # well above always answering one label


@pytest.mark.slow
def test_without_the_ego_state_rows_the_labels_are_not_learnable(recorded: tuple) -> None:
    """Why the ego state is there: the Kinematics rows alone leave the labels ambiguous."""
    train, test, _ = recorded
    kinematics = 10 * 7  # the first 10 rows of the [18, 7] observation
    strip = lambda d: distill.Labelled(d.obs[:, :kinematics], d.actions, d.probs)  # noqa: E731
    policy = distill.fit(strip(train), epochs=20)
    kinematics_only = distill.agreement(policy, strip(test))
    print(f"held-out agreement from the Kinematics rows alone: {kinematics_only:.3f}")
    assert kinematics_only < 0.85
