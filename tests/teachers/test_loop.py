"""The teacher's closed loop: failures become proposals, updates are validated, state resumes."""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

import pytest

from telldrive.evaluation import EpisodeTrace
from telldrive.teachers.loop import (
    LoopConfig,
    LoopState,
    Outcome,
    TeacherLoop,
    paired,
    propose_constraint,
    wilson,
)
from telldrive.teachers.params import DEFAULT_PARAMS, parse_param_lesson
from tests.teachers.test_learning import waiting_scene
from tests.teachers.test_rule import crossing_scene


def trace(scenes: list, actions: list[str], crashed: bool) -> EpisodeTrace:
    return EpisodeTrace(
        scenario=scenes[0].scenario,
        seed=1,
        scenes=scenes,
        actions=actions,  # type: ignore[arg-type]
        rewards=[0.0] * len(scenes),
        infractions=[False] * (len(scenes) - 1) + [crashed],
        crashed=crashed,
        success=False,
    )


def test_a_timeout_behind_a_crawling_crossing_vehicle_proposes_taking_it_as_yielding() -> None:
    t = trace([waiting_scene()] * 8, ["cruise"] * 8, crashed=False)
    param, sign, why = propose_constraint(t, DEFAULT_PARAMS)  # type: ignore[misc]
    assert (param, sign) == ("yield_speed", +1)
    assert "timed out" in why


def test_a_crash_into_a_crossing_vehicle_proposes_more_separation() -> None:
    scene = crossing_scene(15.0, 15.0)
    param, sign, why = propose_constraint(trace([scene], ["speed_up"], True), DEFAULT_PARAMS)  # type: ignore[misc]
    assert (param, sign) == ("buffer_s", +1)
    assert "crossing" in why


def test_a_success_proposes_nothing() -> None:
    t = trace([waiting_scene()], ["cruise"], crashed=False)
    t.success = True
    assert propose_constraint(t, DEFAULT_PARAMS) is None


def test_paired_difference_and_intervals() -> None:
    old = [Outcome(seed=s, success=s % 2 == 0, crashed=False, steps=1) for s in range(10)]
    new = [Outcome(seed=s, success=True, crashed=False, steps=1) for s in range(10)]
    diff, (lo, hi) = paired(new, old)
    assert diff == pytest.approx(0.5)
    assert lo < 0.5 < hi
    assert paired(old, old) == (0.0, (0.0, 0.0))
    with pytest.raises(AssertionError, match="same seeds"):
        paired(new[1:], old[:-1])
    lo, hi = wilson(80, 100)
    assert 0.70 < lo < 0.80 < hi < 0.88


def run_one_round(root: Path) -> TeacherLoop:
    # Intersection seeds 5003-5009 hold a timeout (5003) and a crash (5009) of the default
    # teacher: the round has something to reflect on.
    config = LoopConfig(
        scenario="intersection",
        episodes=7,
        validation_episodes=3,
        reflect_seed=5003,
        validation_seed=5007,
        memory_capacity=20,
    )
    loop = TeacherLoop(config, root)
    loop.run_round(log=lambda s: None)
    return loop


def test_a_round_reflects_validates_and_resumes(tmp_path: Path) -> None:
    loop = run_one_round(tmp_path / "a")
    try:
        st = loop.state
        assert st.rounds_done == 1
        kinds = {x.kind for x in st.lessons}
        assert "memory" in kinds, st.lessons  # the crash's segment was written
        memory = next(x for x in st.lessons if x.kind == "memory")
        assert memory.memory_ids and memory.status in ("kept", "rolled_back")
        if memory.status == "kept":
            assert loop.store.table_counts()["intersection"] >= len(memory.memory_ids)
        constraint = [x for x in st.lessons if x.kind == "constraint"]
        assert constraint, st.lessons  # the timeout's proposal was tried
        lesson = parse_param_lesson("intersection", constraint[0].text)
        assert lesson is not None and lesson.round == 0
        if constraint[0].status == "kept":
            assert getattr(st.params, lesson.param) == lesson.value
        else:
            assert st.params == DEFAULT_PARAMS
        saved = [asdict(x) for x in st.lessons]
    finally:
        loop.close()
    # Resumed: the state is read back, the round is not run again.
    again = LoopState.load(tmp_path / "a" / "loop_state.json")
    assert again.rounds_done == 1 and [asdict(x) for x in again.lessons] == saved
    # Seeded: the same config in a fresh directory gives the same lessons and parameters.
    other = run_one_round(tmp_path / "b")
    try:
        assert [asdict(x) for x in other.state.lessons] == saved
        assert other.state.params == again.params
    finally:
        other.close()
