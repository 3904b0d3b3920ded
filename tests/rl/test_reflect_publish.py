"""What a training run does with its evaluations: flagged episodes go to the teacher's /reflect
(real teacher and memory apps over HTTP), a teacher that is down costs nothing but a count, and
a new best is published only when it is at least as good as the served model."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import httpx
import pytest

from services.memory.app import create_app as memory_app
from services.memory.settings import Settings as MemorySettings
from services.teacher.app import create_app as teacher_app
from services.teacher.settings import Settings as TeacherSettings
from telldrive import registry
from telldrive.evaluation import EpisodeTrace
from telldrive.rl import TrainConfig
from telldrive.rl.reflect import Reflector, is_flagged
from telldrive.rl.trainer import Trainer
from tests.services.student.helpers import make_checkpoint
from tests.services.teacher.helpers import free_port, load_scene, serve

#: Real training runs against a real memory and teacher.
pytestmark = pytest.mark.slow

TOKEN = "reflect-token"
TINY: dict[str, Any] = {
    "steps": 60,
    "num_envs": 1,
    "rollout_steps": 30,
    "batch_size": 16,
    "epochs": 1,
    "eval_every": 30,
    "eval_episodes": 3,
    "env_config": {"duration": 8},
}


def records(run: Path) -> list[dict[str, Any]]:
    return [json.loads(line) for line in (run / "log.jsonl").read_text().splitlines()]


def trace(seed: int, actions: list[str], crashed: bool = False) -> EpisodeTrace:
    scene = load_scene("intersection")
    n = len(actions)
    return EpisodeTrace(
        "intersection", seed, [scene] * n, actions, [0.0] * n, [False] * (n - 1) + [crashed],  # type: ignore[arg-type]
        crashed=crashed,
    )  # fmt: skip


def test_flagged_evaluation_episodes_become_lessons_in_memory(tmp_path: Path) -> None:
    memory_settings = MemorySettings(db_path=str(tmp_path / "m.sqlite3"), api_token=TOKEN)
    with serve(memory_app(memory_settings)) as memory:
        settings = TeacherSettings(memory_url=memory.url, api_token=TOKEN)
        with serve(teacher_app(settings)) as teacher:
            # delta 0.01: any conflict at all flags the episode, whatever the policy learned
            cfg = TrainConfig(
                scenario="intersection", algo="v-ppo", seed=3, reflect_url=teacher.url,
                reflect_per_eval=1, reflect_delta=0.01, **TINY,
            )  # fmt: skip
            Trainer(cfg, tmp_path / "run", progress=False, reflect_token=TOKEN).train()
            lessons = httpx.get(f"{memory.url}/lessons", params={"scenario": "intersection"})
            reflections = httpx.get(f"{teacher.url}/metrics").text
    rs = records(tmp_path / "run")
    final = rs[-1]
    assert final["type"] == "reflect", final
    evals = [r for r in rs if r["type"] == "eval"]
    assert len(evals) == 2
    # two evaluations of three flagged episodes, one sent from each (a repeat is never sent)
    assert final["reflect_flagged"] == 6 and final["reflect_failed"] == 0
    assert 1 <= final["reflect_sent"] <= 2
    assert final["reflect_sent"] + final["reflect_skipped"] == 6
    assert final["reflect_lessons"] == 3 * final["reflect_sent"]  # constraint, prompt, policy
    assert lessons.status_code == 200
    assert len(lessons.json()) == final["reflect_lessons"]
    assert {x["kind"] for x in lessons.json()} == {"constraint", "prompt", "policy"}
    assert 'telldrive_teacher_reflections_total{outcome="flagged"}' in reflections
    train = [r for r in rs if r["type"] == "train"]
    assert train[-1]["reflect_sent"] <= final["reflect_sent"]  # counts in the train records too


def test_a_teacher_that_is_down_only_counts_failures(tmp_path: Path) -> None:
    cfg = TrainConfig(
        scenario="intersection", algo="v-ppo", reflect_url=f"http://127.0.0.1:{free_port()}",
        reflect_delta=0.01, reflect_timeout_s=2.0, **{**TINY, "steps": 30},
    )  # fmt: skip
    state = Trainer(cfg, tmp_path / "run", progress=False).train()
    assert state.global_step == 30
    final = records(tmp_path / "run")[-1]
    assert final["type"] == "reflect" and final["reflect_sent"] == 0
    assert final["reflect_failed"] == 2 and "ConnectError" in final["last_error"]


def test_reflector_flags_crashes_and_risk_and_keeps_to_its_budget() -> None:
    calm = trace(1, ["cruise"] * 3)  # its scene: minimum TTCP 2.4 s, Omega 0.41
    assert not is_flagged(calm, delta=1.0) and is_flagged(calm, delta=0.4)
    assert is_flagged(trace(1, ["cruise"] * 3, crashed=True), delta=1.0)
    assert not is_flagged(EpisodeTrace("intersection", 1), delta=0.01)  # no steps
    r = Reflector(f"http://127.0.0.1:{free_port()}", per_eval=2, delta=1.0, timeout_s=1.0)
    r.begin_evaluation()
    assert r.offer(trace(1, ["cruise", "speed_up"], crashed=True))
    assert not r.offer(trace(1, ["cruise", "speed_up"], crashed=True))  # the same episode again
    assert r.offer(trace(2, ["slow_down"], crashed=True))
    assert not r.offer(trace(3, ["slow_down"], crashed=True))  # over this evaluation's budget
    r.begin_evaluation()
    assert r.offer(trace(3, ["slow_down"], crashed=True))
    r.close(5.0)
    assert r.counts() == {
        "reflect_flagged": 5,
        "reflect_skipped": 2,
        "reflect_sent": 0,
        "reflect_failed": 3,
        "reflect_lessons": 0,
    }


def test_a_run_does_not_replace_a_better_served_model_unless_told_to(tmp_path: Path) -> None:
    reg = tmp_path / "registry"
    served = registry.publish(
        make_checkpoint(tmp_path / "ckpt", "intersection"), reg, "intersection",
        score=registry.Score(1.0, 1e6),
    )  # fmt: skip
    cfg = TrainConfig(scenario="intersection", algo="v-ppo", **{**TINY, "steps": 30})
    Trainer(cfg, tmp_path / "run1", progress=False, registry=reg).train()
    assert registry.current(reg, "intersection") == served
    (skipped,) = [r for r in records(tmp_path / "run1") if r["type"].startswith("publish")]
    assert skipped["type"] == "publish_skipped" and skipped["served_version"] == 1

    Trainer(cfg, tmp_path / "run2", progress=False, registry=reg, publish_always=True).train()
    pointer = registry.current(reg, "intersection")
    assert pointer is not None and pointer.version == 2 and pointer.score is not None
    (published,) = [r for r in records(tmp_path / "run2") if r["type"] == "publish"]
    assert published["version"] == 2
    assert published["success_rate"] == pointer.score.success_rate
