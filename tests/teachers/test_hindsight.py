"""Hindsight reflection: a failed episode replayed to its point of no return gives a correction
that really reaches the exit, and the rule teacher acts on it in a similar scene."""

from __future__ import annotations

from pathlib import Path

from telldrive.driving import action_index, make_env
from telldrive.driving.scene import scene_features
from telldrive.evaluation import EpisodeTrace
from telldrive.memory import MemoryStore, StoreConfig
from telldrive.teachers.hindsight import point_of_no_return
from telldrive.teachers.loop import drive, hindsight_record
from telldrive.teachers.rule import RuleTeacher

#: A reflection seed on which the rule teacher crashes on the intersection (cruise at step 12).
CRASH_SEED = 100024
FAST = {"simulation": "fast"}


def _teacher_episode(seed: int) -> EpisodeTrace:
    traces: list[EpisodeTrace] = []
    drive(RuleTeacher(), "intersection", [seed], {}, traces)
    return traces[0]


def _outcome(seed: int, actions: list[str]) -> dict[str, bool]:
    env = make_env("intersection", FAST)
    env.reset(seed=seed)
    info: dict[str, bool] = {}
    for name in actions:
        _, _, terminated, truncated, info = env.step(action_index(env, name))
        if terminated or truncated:
            break
    env.close()
    return {"success": bool(info["success"]), "crashed": bool(info["crashed"])}


def test_the_correction_of_a_crash_reaches_the_exit_when_replayed() -> None:
    trace = _teacher_episode(CRASH_SEED)
    assert trace.crashed
    fix = point_of_no_return("intersection", FAST, CRASH_SEED, trace.actions)
    assert fix is not None and fix.action != fix.taken == trace.actions[fix.step]
    replayed = _outcome(CRASH_SEED, [*trace.actions[: fix.step], *fix.plan])
    assert replayed == {"success": True, "crashed": False}


def test_actions_that_do_not_fail_are_not_corrected() -> None:
    trace = _teacher_episode(CRASH_SEED)
    fix = point_of_no_return("intersection", FAST, CRASH_SEED, trace.actions)
    assert fix is not None
    good = [*trace.actions[: fix.step], *fix.plan]
    assert point_of_no_return("intersection", FAST, CRASH_SEED, good) is None


def test_the_rule_teacher_takes_the_hindsight_correction_in_that_scene(tmp_path: Path) -> None:
    trace = _teacher_episode(CRASH_SEED)
    fix = point_of_no_return("intersection", FAST, CRASH_SEED, trace.actions)
    rec = hindsight_record(trace, {}, episode=7)
    assert fix is not None and rec is not None
    assert rec.source == "hindsight" and not rec.crashed and rec.action == fix.action
    scene = trace.scenes[fix.step]
    assert rec.z == scene_features(scene).tolist()
    assert RuleTeacher().advise_one(scene).action == fix.taken  # what it did then
    store = MemoryStore(StoreConfig(db_path=str(tmp_path / "m.sqlite3"), capacity=10)).open()
    try:
        (written,) = store.add([rec]).results
        advice = RuleTeacher(memory=store).advise_one(scene)
    finally:
        store.close()
    assert advice.action == fix.action
    assert f"memory #{written.id} (similarity 1.000, episode 7)" in advice.reasoning
    assert "replayed in hindsight" in advice.reasoning
