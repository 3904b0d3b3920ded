"""la-ppo's in-process teacher loop: flagged evaluation episodes reach memory, D_T, the teacher's
parameters and sigma; the loop's state is checkpointed, and a resumed run equals an
uninterrupted one."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from telldrive.driving.scene import FEATURE_DIM
from telldrive.memory import MemoryStore, StoreConfig
from telldrive.rl.config import TrainConfig
from telldrive.rl.trainer import Trainer
from telldrive.schemas import MemoryCreate
from telldrive.teachers import RuleTeacher

pytestmark = pytest.mark.slow

# Seed 3 with these settings flags evaluation episodes at both evaluations (measured).
CFG = {
    "scenario": "intersection",
    "algo": "la-ppo",
    "seed": 3,
    "steps": 200,
    "num_envs": 2,
    "rollout_steps": 100,
    "batch_size": 32,
    "epochs": 2,
    "eval_every": 100,
    "eval_episodes": 3,
    "teacher_fraction": 0.5,
    "reflect_validation_episodes": 4,
    "env_config": {"duration": 8},
}


def records(run: Path, kind: str) -> list[dict]:
    rs = [json.loads(x) for x in (run / "log.jsonl").read_text().splitlines()]
    drop = {"sps", "learn_share", "decision_ms"}
    return [{k: v for k, v in r.items() if k not in drop} for r in rs if r["type"] == kind]


def memories(run: Path) -> list[tuple]:
    store = MemoryStore(StoreConfig(db_path=str(run / "memory.sqlite3"), capacity=0)).open()
    try:
        page = store.list_memories(None, 1000, 0)
        return [(m.action, m.crashed, m.source, m.episode, tuple(m.z)) for m in page.items]
    finally:
        store.close()


def test_flagged_evaluations_feed_memory_d_t_and_sigma_and_resume_exactly(tmp_path: Path) -> None:
    cfg = TrainConfig(**CFG)  # type: ignore[arg-type]
    full = Trainer(cfg, tmp_path / "full", progress=False)
    full.train()
    reflected = records(tmp_path / "full", "reflect_local")
    assert reflected, "no evaluation episode was flagged"
    last = reflected[-1]
    assert last["reflect_memory"] > 0 and last["reflect_corrections"] > 0
    # The corrections joined D_T on top of the teacher's labels of the guided rollouts.
    guided_labels = sum(
        round(r["teacher_coverage"] * r["steps"]) for r in records(tmp_path / "full", "train")
    )
    assert full.teacher_data.size == guided_labels + last["reflect_corrections"]
    # A lesson on the student tightens sigma, and the logged sigma follows.
    if last["reflect_student_lessons"]:
        assert full.state.sigma_scale < 1.0
    # The run's memory holds the crash segments with what was done, and the corrections.
    mem = memories(tmp_path / "full")
    # The run's memory: the guided rollouts' new scenes (written at steps 0 and 100, with what
    # was done and its outcome), then the flagged episodes' segments and corrections.
    written = last["reflect_memory"] + last["memory_scenes"]
    assert 0 < len(mem) <= written  # near-duplicates update a record
    assert last["memory_scenes"] <= 2 * cfg.memory_writes
    assert any(m[3] == 0 for m in mem) and all(m[3] in (0, 100, 200) for m in mem)
    assert isinstance(full.teacher, RuleTeacher) and full.teacher.memory is not None

    Trainer(cfg, tmp_path / "part", progress=False).train(max_iterations=1)
    # As if the process had been killed after writing memory past its last checkpoint.
    store = MemoryStore(StoreConfig(db_path=str(tmp_path / "part" / "memory.sqlite3"))).open()
    store.add([MemoryCreate(scenario="intersection", z=[0.5] * FEATURE_DIM, scene_text="lost",
                            action="speed_up", reasoning="after the checkpoint", reward=0.0,
                            crashed=True, omega=1.0, episode=150)])  # fmt: skip
    store.close()
    resumed = Trainer.resume(tmp_path / "part", progress=False)
    resumed.train()
    for kind in ("train", "eval", "reflect_local"):
        assert records(tmp_path / "full", kind) == records(tmp_path / "part", kind), kind
    assert memories(tmp_path / "full") == memories(tmp_path / "part")
    assert resumed.state.lessons == full.state.lessons
    assert resumed.state.sigma_scale == full.state.sigma_scale
    for (k, va), vb in zip(
        full.policy.state_dict().items(), resumed.policy.state_dict().values(), strict=True
    ):
        assert torch.equal(va, vb), k


def test_the_loop_can_be_turned_off(tmp_path: Path) -> None:
    cfg = TrainConfig(**{**CFG, "steps": 100, "reflect_local": False})  # type: ignore[arg-type]
    t = Trainer(cfg, tmp_path / "off", progress=False)
    t.train()
    assert records(tmp_path / "off", "reflect_local") == []
    assert not (tmp_path / "off" / "memory.sqlite3").exists()
    assert t.state.sigma_scale == 1.0


def test_a_run_starts_from_given_teacher_parameters_and_keeps_them(tmp_path: Path) -> None:
    params = {"buffer_s": 0.0, "zone_m": 3.0}
    cfg = TrainConfig(**{**CFG, "steps": 100, "teacher_params": params})  # type: ignore[arg-type]
    t = Trainer(cfg, tmp_path / "p", progress=False)
    t.train()
    assert isinstance(t.teacher, RuleTeacher)
    assert (t.teacher.params.buffer_s, t.teacher.params.zone_m) == (0.0, 3.0)
    assert t.teacher.params.min_gap_m == RuleTeacher().params.min_gap_m  # the rest: defaults
    again = Trainer.resume(tmp_path / "p", progress=False)
    assert again.state.teacher_params == params


@pytest.mark.parametrize(
    ("over", "field"),
    [
        ({"teacher_params": {"buffer_s": -1.0}}, "teacher_params.buffer_s"),
        ({"teacher_params": {"nope": 1.0}}, "teacher_params.nope"),
        ({"teacher_params": {"buffer_s": 0.0}, "algo": "v-ppo"}, "teacher_params"),
    ],
)
def test_bad_teacher_parameters_are_refused_naming_the_field(over: dict, field: str) -> None:
    with pytest.raises(ValueError, match=field.replace(".", r"\.")):
        TrainConfig(**{**CFG, **over})  # type: ignore[arg-type]
