"""Hindsight in training (``hindsight_every``): the student's own crashes, replayed to their
decisive step, become corrected pairs D_H that it is trained on; the rounds are seeded apart
from every other seed of the run, checkpointed, and a resumed run equals an uninterrupted one."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from telldrive.driving import action_index, make_env
from telldrive.evaluation import EpisodeTrace
from telldrive.rl.config import TrainConfig
from telldrive.rl.reflect import hindsight_corrections
from telldrive.rl.trainer import Trainer
from telldrive.teachers.loop import drive
from telldrive.teachers.rule import RuleTeacher
from tests.rl.test_reflect_local import CFG as REFLECT_CFG

#: The rule teacher crashes on this intersection seed (tests/teachers/test_hindsight.py).
CRASH_SEED = 100024

# Seed 3 with the reflection test's settings (full-length episodes) crashes in the first
# round's episodes, and replay corrects one of them (measured).
CFG = {
    **{k: v for k, v in REFLECT_CFG.items() if k != "env_config"},
    "hindsight_every": 100,
    "hindsight_episodes": 6,
}


def records(run: Path, kind: str) -> list[dict]:
    rs = [json.loads(x) for x in (run / "log.jsonl").read_text().splitlines()]
    drop = {"sps", "learn_share", "decision_ms", "seconds"}
    return [{k: v for k, v in r.items() if k not in drop} for r in rs if r["type"] == kind]


def test_a_crash_becomes_its_decisive_observation_and_the_action_that_still_arrives() -> None:
    traces: list[EpisodeTrace] = []
    drive(RuleTeacher(), "intersection", [CRASH_SEED], {}, traces)
    (trace,) = traces
    assert trace.crashed
    found = hindsight_corrections("intersection", {}, traces, nodes=300)
    assert (found.episodes, found.crashes, len(found.corrections)) == (1, 1, 1)
    obs, action = found.corrections[0]
    step = next(i for i, o in enumerate(trace.observations) if o is obs)
    assert action != trace.actions[step]
    # Replayed with the correction there, the episode does not crash at the same step.
    env = make_env("intersection", {})
    env.reset(seed=CRASH_SEED)
    for name in [*trace.actions[:step], action]:
        info = env.step(action_index(env, name))[4]
    env.close()
    assert not info["crashed"]


def test_episodes_that_did_not_crash_are_not_replayed() -> None:
    traces: list[EpisodeTrace] = []
    drive(RuleTeacher(), "intersection", [0], {}, traces)
    assert not traces[0].crashed
    found = hindsight_corrections("intersection", {}, traces, nodes=300)
    assert (found.crashes, found.corrections, found.nodes) == (0, [], 0)


@pytest.mark.slow
def test_rounds_feed_d_h_the_student_trains_on_it_and_a_resumed_run_equals(tmp_path: Path) -> None:
    cfg = TrainConfig(**CFG)  # type: ignore[arg-type]
    full = Trainer(cfg, tmp_path / "full", progress=False)
    full.train()
    rounds = records(tmp_path / "full", "hindsight")
    assert [r["step"] for r in rounds] == [100, 200]
    assert [r["seed"] for r in rounds] == [60000, 60006]  # new episodes each round
    assert rounds[0]["crashes"] >= 1 and rounds[0]["corrections"] >= 1
    assert full.hindsight_data.size == sum(r["corrections"] for r in rounds)
    assert rounds[-1]["hindsight_set"] == full.hindsight_data.size
    # The update after the first correction trains on D_H.
    train = records(tmp_path / "full", "train")
    assert "hindsight_loss" not in train[0] and train[1]["hindsight_loss"] > 0
    names = full.names
    labels = full.hindsight_data.actions[: full.hindsight_data.size]
    assert sorted(names[a] for a in labels) == sorted(a for r in rounds for a in r["corrected_to"])

    Trainer(cfg, tmp_path / "part", progress=False).train(max_iterations=1)
    resumed = Trainer.resume(tmp_path / "part", progress=False)
    assert resumed.hindsight_data.size == rounds[0]["corrections"]
    resumed.train()
    for kind in ("train", "eval", "hindsight"):
        assert records(tmp_path / "full", kind) == records(tmp_path / "part", kind), kind
    assert np.array_equal(resumed.hindsight_data.obs, full.hindsight_data.obs)
    for (k, va), vb in zip(
        full.policy.state_dict().items(), resumed.policy.state_dict().values(), strict=True
    ):
        assert torch.equal(va, vb), k


def test_hindsight_seeds_are_kept_apart_and_other_algorithms_are_refused() -> None:
    cfg = TrainConfig(scenario="intersection", steps=3200, hindsight_every=1600)
    assert cfg.used_seeds()["hindsight_seed"] == range(60000, 60000 + 3 * 16)
    with pytest.raises(ValueError, match="select_seed: validation seeds 60000-60099 overlap"):
        TrainConfig(
            scenario="intersection",
            steps=3200,
            hindsight_every=1600,
            select_every=1600,
            select_seed=60000,
        )
    # rounds that would drive the evaluation's episodes (which reflection learns from)
    with pytest.raises(
        ValueError, match="hindsight_seed: hindsight seeds 9990-10037 overlap eval_seed's"
    ):
        TrainConfig(scenario="intersection", steps=3200, hindsight_every=1600, hindsight_seed=9990)
    with pytest.raises(ValueError, match=r"hindsight_every: .*la-ppo's.*not v-ppo's"):
        TrainConfig(scenario="intersection", algo="v-ppo", hindsight_every=1600)
