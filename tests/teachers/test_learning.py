"""The rule teacher learns: typed parameters set by lessons, memory of bad outcomes and of
reflection's corrections, and reasoning that names the rule (or memory) that decided."""

from __future__ import annotations

from pathlib import Path

import pytest

from telldrive.driving import action_index, make_env, scene_from_env
from telldrive.driving.scene import scene_features
from telldrive.memory import MemoryStore, StoreConfig
from telldrive.schemas import MemoryCreate, Scene, SearchRequest, SearchResponse
from telldrive.teachers import RuleTeacher
from telldrive.teachers.params import (
    DEFAULT_PARAMS,
    InvalidLesson,
    ParamLesson,
    RuleParams,
    parse_param_lesson,
)
from tests.teachers.test_rule import highway_scene, vehicle


def waiting_scene() -> Scene:
    """The ego vehicle stopped 8 m before a conflict point; a crossing vehicle crawls (1 m/s)
    3 m before it: the intersection's deadlock, each waiting for the other."""
    return highway_scene(
        [vehicle("crossing", 8.0, 3.0, 1.0)],
        speed=0.0,
        vx=0.0,
        target_speed=0.0,
        target_speeds=[0.0, 4.5, 9.0],
    )


# -- parameters and lessons ------------------------------------------------------------------


def test_defaults_are_the_rules_as_written() -> None:
    scene = waiting_scene()
    assert RuleTeacher(params=RuleParams()).advise_one(scene).action == (
        RuleTeacher().advise_one(scene).action
    )


@pytest.mark.parametrize(
    ("values", "field"),
    [({"buffer_s": -0.1}, "buffer_s"), ({"gap_accept": 9.0}, "gap_accept"), ({"nope": 1}, "nope")],
)
def test_a_bad_parameter_is_refused_naming_it(values: dict[str, float], field: str) -> None:
    with pytest.raises(InvalidLesson, match=field):
        DEFAULT_PARAMS.changed(**values)


def test_a_lesson_sets_a_parameter_that_changes_the_decision() -> None:
    scene = waiting_scene()
    before = RuleTeacher().advise_one(scene)
    assert before.action != "speed_up"
    assert "speed_up is ruled out" in before.reasoning  # the deciding rule is written
    lesson = ParamLesson(
        scenario="intersection",
        param="yield_speed",
        value=1.5,
        previous=0.0,
        reason="Timed out waiting for a crawling crossing vehicle that yields.",
        round=2,
        episode=17,
    )
    after = RuleTeacher(params=lesson.apply(DEFAULT_PARAMS), lessons=[lesson.text()])
    advice = after.advise_one(scene)
    assert advice.action == "speed_up"
    assert "yield_speed = 1.5 (default 0)" in advice.reasoning
    assert "round 2; episode 17" in advice.reasoning  # where the lesson came from


def test_a_lesson_travels_as_text_and_is_read_back() -> None:
    lesson = ParamLesson(
        scenario="merge", param="gap_accept", value=1.2, previous=1.0, reason="Cut in.", round=0
    )
    assert parse_param_lesson("merge", lesson.text()) == lesson
    assert parse_param_lesson("merge", "Keep a safe gap.") is None  # a text-only lesson


@pytest.mark.parametrize(
    ("text", "why"),
    [
        ("x [param speed_limit = 3 (was 2)]", "unknown rule parameter 'speed_limit'"),
        ("x [param buffer_s = 7 (was 0.3)]", "buffer_s: Input should be less than or equal to 2"),
    ],
)
def test_an_invalid_lesson_is_refused_with_a_message(text: str, why: str) -> None:
    with pytest.raises(InvalidLesson, match=why):
        parse_param_lesson("intersection", text)


# -- memory ----------------------------------------------------------------------------------


@pytest.fixture
def store(tmp_path: Path) -> MemoryStore:
    s = MemoryStore(StoreConfig(db_path=str(tmp_path / "m.sqlite3"), capacity=50)).open()
    yield s  # type: ignore[misc]
    s.close()


def record(scene: Scene, action: str, crashed: bool, source: str = "episode") -> MemoryCreate:
    return MemoryCreate(
        scenario=scene.scenario,
        z=scene_features(scene).tolist(),
        scene_text="test",
        action=action,  # type: ignore[arg-type]
        reasoning="test",
        reward=0.0,
        crashed=crashed,
        omega=1.0,
        source=source,  # type: ignore[arg-type]
        episode=3,
    )


def test_an_action_that_ended_in_a_crash_in_a_similar_scene_is_not_repeated(
    store: MemoryStore,
) -> None:
    scene = highway_scene()
    first = RuleTeacher().advise_one(scene).action
    assert first == "speed_up"
    (written,) = store.add([record(scene, first, crashed=True)]).results
    advice = RuleTeacher(memory=store).advise_one(scene)
    assert advice.action != first
    assert f"memory #{written.id} (similarity 1.000, episode 3)" in advice.reasoning
    assert "memory: speed_up is not repeated" in advice.reasoning


def test_a_good_outcome_in_memory_changes_nothing(store: MemoryStore) -> None:
    scene = highway_scene()
    store.add([record(scene, "speed_up", crashed=False)])
    assert RuleTeacher(memory=store).advise_one(scene).action == "speed_up"


def test_reflections_corrected_action_is_weighed_but_never_over_safety(
    store: MemoryStore,
) -> None:
    free = highway_scene()
    store.add([record(free, "cruise", crashed=False, source="reflection")])
    advice = RuleTeacher(memory=store).advise_one(free)
    assert advice.action == "cruise"  # both safe: the correction decides
    assert "reflection corrected it to cruise" in advice.reasoning
    # A stopped car 25 m ahead: speeding up is unsafe, a correction to it does not override.
    blocked = highway_scene([vehicle("following", 25.0, 0.0, 0.0)])
    store.add([record(blocked, "speed_up", crashed=False, source="reflection")])
    assert RuleTeacher(memory=store).advise_one(blocked).action == "slow_down"


def test_a_dissimilar_scene_is_not_affected(store: MemoryStore) -> None:
    scene = highway_scene()
    other = highway_scene([vehicle("following", 25.0, 0.0, 0.0)], speed=5.0, vx=5.0)
    store.add([record(other, "speed_up", crashed=True)])
    assert RuleTeacher(memory=store).advise_one(scene).action == "speed_up"


class BrokenMemory:
    def search(self, request: SearchRequest) -> SearchResponse:
        raise ConnectionError("memory service down")


def test_a_failing_memory_degrades_to_memoryless_advice_and_is_counted() -> None:
    teacher = RuleTeacher(memory=BrokenMemory())
    scene = highway_scene()
    assert teacher.advise_one(scene).action == RuleTeacher().advise_one(scene).action
    assert teacher.memory_errors == 1


# -- reasoning -------------------------------------------------------------------------------


def test_merge_reasoning_names_the_rule_that_decides() -> None:
    """Regression (issue 18): on merge seed 0 the teacher rated every action safe, said the road
    was clear to progress, and slowed down without saying why."""
    env = make_env("merge")
    env.reset(seed=0)
    teacher = RuleTeacher()
    seen = []
    for _ in range(5):
        advice = teacher.advise_one(scene_from_env(env))
        last = advice.reasoning.splitlines()[-1]
        assert last.startswith(f"Decision: {advice.action}, by the rule: ")
        if advice.action == "slow_down":
            assert "progress" not in last  # slowing down is never explained by progress
        seen.append(last)
        env.step(action_index(env, advice.action))
    env.close()
    assert any(s.startswith("Decision: slow_down") and "on the ramp" in s for s in seen), seen
