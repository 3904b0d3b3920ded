"""The teacher's closed loop: failures become proposals, updates are validated, state resumes."""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path
from typing import Any

import pytest

from telldrive.evaluation import EpisodeTrace
from telldrive.teachers.loop import (
    LoopConfig,
    LoopState,
    Outcome,
    TeacherLoop,
    drive,
    line_search,
    paired,
    propose_constraint,
    wilson,
)
from telldrive.teachers.params import DEFAULT_PARAMS, ParamLesson, RuleParams, parse_param_lesson
from telldrive.teachers.rule import RuleTeacher
from tests.teachers.test_learning import waiting_scene
from tests.teachers.test_rule import crossing_scene, highway_scene, vehicle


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


def test_a_timeout_with_no_separation_left_relaxes_the_conflict_zone() -> None:
    # Stopped; a crossing vehicle at speed 10 m from the point: the occupancy test holds it back.
    scene = highway_scene(
        [vehicle("crossing", 8.0, 10.0, 9.0)],
        speed=0.0,
        vx=0.0,
        target_speed=0.0,
        target_speeds=[0.0, 4.5, 9.0],
    )
    t = trace([scene] * 8, ["cruise"] * 8, crashed=False)
    assert propose_constraint(t, DEFAULT_PARAMS)[:2] == ("buffer_s", -1)  # type: ignore[index]
    no_buffer = DEFAULT_PARAMS.changed(buffer_s=0.0)
    assert propose_constraint(t, no_buffer)[:2] == ("zone_m", -1)  # type: ignore[index]


def test_line_search_tries_multiples_of_the_step_within_the_bounds() -> None:
    lesson = ParamLesson(
        scenario="intersection", param="buffer_s", value=0.2, previous=0.3, reason="timed out"
    )
    assert [x.value for x in line_search(lesson)] == [0.2, 0.1, 0.0]
    near = lesson.model_copy(update={"previous": 0.15, "value": 0.05})
    assert [x.value for x in line_search(near)] == [0.05, 0.0]  # the bound stops the rest
    up = ParamLesson(
        scenario="intersection", param="zone_m", value=4.5, previous=4.0, reason="crashed"
    )
    assert [x.value for x in line_search(up, (1, 2))] == [4.5, 5.0]
    assert all(x.reason == "crashed" and x.previous == 4.0 for x in line_search(up))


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


def run_one_round(
    root: Path, workers: int = 1, drive_log: Path | None = None, hindsight: bool = False
) -> TeacherLoop:
    # Intersection seeds 5003-5009 hold a timeout (5003) and a crash (5009) of the default
    # teacher: the round has something to reflect on.
    config = LoopConfig(
        scenario="intersection",
        episodes=7,
        validation_episodes=3,
        reflect_seed=5003,
        validation_seed=5007,
        memory_capacity=20,
        workers=workers,
        hindsight=hindsight,
    )
    loop = TeacherLoop(config, root, drive_log=drive_log)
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
        lessons = [parse_param_lesson("intersection", x.text) for x in constraint]
        assert all(x is not None and x.round == 0 for x in lessons)
        kept = [x for x, rec in zip(lessons, constraint, strict=True) if rec.status == "kept"]
        assert len(kept) <= 1  # one kept constraint per round
        if kept:
            k = kept[0]
            assert k is not None and getattr(st.params, k.param) == k.value
            # the best of its line search on the validation seeds, and a gain
            same = [
                rec.paired_diff
                for x, rec in zip(lessons, constraint, strict=True)
                if x is not None and (x.param, x.previous) == (k.param, k.previous)
            ]
            kept_diff = next(rec.paired_diff for rec in constraint if rec.status == "kept")
            assert kept_diff > 0 and kept_diff == max(same)
        else:
            assert st.params == DEFAULT_PARAMS
            assert all(rec.paired_diff <= 0 for rec in constraint)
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


def test_a_round_on_two_processes_is_the_round_on_one(tmp_path: Path) -> None:
    def hits(loop: TeacherLoop) -> list[tuple[int, str, int]]:
        loop.store.flush_hits()
        page = loop.store.list_memories("intersection", 100, 0)
        return [(m.id, m.action, m.hit_count) for m in page.items]

    # with hindsight: the failures' replays are shared between the processes too
    one = run_one_round(tmp_path / "one", hindsight=True)
    two = run_one_round(tmp_path / "two", workers=2, hindsight=True)
    try:
        memory = next(x for x in one.state.lessons if x.kind == "memory")
        assert "2 failures replayed" in memory.text, memory.text  # one in each process
        assert [asdict(x) for x in two.state.lessons] == [asdict(x) for x in one.state.lessons]
        assert two.state.params == one.state.params
        assert two.state.validation == one.state.validation
        assert hits(two) == hits(one) and sum(n for *_, n in hits(one)) > 0
        seeds = range(5003, 5008)
        traces_one: list[EpisodeTrace] = []
        traces_two: list[EpisodeTrace] = []
        assert two.drive(seeds, traces=traces_two) == one.drive(seeds, traces=traces_one)
        assert [t.actions for t in traces_two] == [t.actions for t in traces_one]
    finally:
        one.close()
        two.close()


def test_a_round_cut_off_and_run_again_drives_only_what_it_had_not(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """With a drive log, a round run again (after a crash, on another machine) reads the
    drives it had made from the log: only its reflection sessions and the drives after the
    cut are driven again, and the round decides as the uninterrupted one did, memory hit
    counts included. A line cut off mid-write is ignored."""
    import telldrive.teachers.loop as loop_module

    def hits(loop: TeacherLoop) -> list[tuple[int, int]]:
        loop.store.flush_hits()
        return [(m.id, m.hit_count) for m in loop.store.list_memories("intersection", 100, 0).items]

    real, calls = loop_module.drive, list[int]()

    def counted(*args: Any, **kwargs: Any) -> Any:
        calls.append(len(args[2]))
        return real(*args, **kwargs)

    monkeypatch.setattr(loop_module, "drive", counted)
    log = tmp_path / "drives.jsonl"
    whole = run_one_round(tmp_path / "whole", drive_log=log)
    driven = len(calls)
    lines = log.read_text().splitlines()
    assert driven >= 3 and len(lines) == driven - 1  # every drive but the reflection's
    cut = tmp_path / "cut.jsonl"
    cut.write_text("\n".join(lines[:2]) + "\n" + lines[2][: len(lines[2]) // 2])
    calls.clear()
    again = run_one_round(tmp_path / "again", drive_log=cut)
    try:
        assert len(calls) == driven - 2  # the reflection and the drives after the cut
        assert [asdict(x) for x in again.state.lessons] == [asdict(x) for x in whole.state.lessons]
        assert again.state.params == whole.state.params
        assert again.state.validation == whole.state.validation
        assert hits(again) == hits(whole) and sum(n for _, n in hits(whole)) > 0
        assert len(cut.read_text().splitlines()) == len(lines) + 1  # the torn line stays
    finally:
        whole.close()
        again.close()


def test_a_dead_worker_costs_time_not_the_round(
    tmp_path: Path, caplog: pytest.LogCaptureFixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A worker process killed (out of memory, by an operator) between two drives or during
    one: its share is driven in the loop's own process, with a warning, and the outcomes and
    memory hit counts are still those of one process; the next drive starts a new pool."""
    import multiprocessing
    import os
    import signal
    import time

    import telldrive.teachers.loop as loop_module

    config = LoopConfig(scenario="intersection", memory_capacity=20, workers=2)
    one, two = TeacherLoop(config, tmp_path / "one"), TeacherLoop(config, tmp_path / "two")
    one.config = LoopConfig(scenario="intersection", memory_capacity=20, workers=1)

    def kill_workers() -> int:
        children = multiprocessing.active_children()
        for child in children:
            if child.pid is not None:
                os.kill(child.pid, signal.SIGKILL)
        return len(children)

    try:
        seeds = list(range(5003, 5009))
        want = one.drive(seeds)
        assert two.drive(seeds) == want  # the pool started, a share each
        assert kill_workers() == 1
        deadline = time.monotonic() + 30
        while not two._pool._broken and time.monotonic() < deadline:  # the pool notices
            time.sleep(0.05)
        with caplog.at_level("WARNING", logger="telldrive.teachers.loop"):
            assert two.drive(seeds) == want  # killed while idle: a new pool
            # killed during the drive (while this process drives its own share): its share
            # is driven here
            real, killed = loop_module.drive, list[int]()

            def drive_and_kill(*args: Any, **kwargs: Any) -> Any:
                if not killed:
                    killed.append(kill_workers())
                return real(*args, **kwargs)

            monkeypatch.setattr(loop_module, "drive", drive_and_kill)
            got = two.drive(seeds)
            monkeypatch.setattr(loop_module, "drive", real)
        assert got == want and killed == [1]
        assert any("worker pool was broken" in r.getMessage() for r in caplog.records)
        assert any("driven in this process" in r.getMessage() for r in caplog.records)
        assert two.drive(seeds[:2]) == want[:2]  # and the loop drives on
    finally:
        one.close()
        two.close()


def test_drive_batches_the_episodes_and_gets_those_of_one_by_one() -> None:
    """The teacher's sessions run as one batch by default; the outcomes and the traces are
    those of one episode at a time (``simulation: fast``), in seed order, for seeds that need
    not be consecutive."""
    seeds = [800006, 5, 800003, 12]
    batched_traces: list[EpisodeTrace] = []
    alone_traces: list[EpisodeTrace] = []
    batched = drive(RuleTeacher(), "intersection", seeds, None, batched_traces)
    alone = drive(RuleTeacher(), "intersection", seeds, {"simulation": "fast"}, alone_traces)
    assert [o.seed for o in batched] == seeds
    assert batched == alone
    assert [t.seed for t in batched_traces] == seeds
    assert [t.actions for t in batched_traces] == [t.actions for t in alone_traces]
    assert [t.rewards for t in batched_traces] == [t.rewards for t in alone_traces]


def test_the_predictive_teachers_failures_propose_its_margin() -> None:
    from telldrive.teachers.loop import propose_margin

    scene = crossing_scene(20.0, 20.0)
    param, sign, why = propose_margin(trace([scene], ["cruise"], crashed=True))  # type: ignore[misc]
    assert (param, sign) == ("predict_margin_m", +1) and "ended in a crash" in why
    param, sign, why = propose_margin(trace([scene], ["slow_down"], crashed=False))  # type: ignore[misc]
    assert (param, sign) == ("predict_margin_m", -1) and "timed out" in why


def test_a_round_of_the_predictive_teachers_loop(tmp_path: Path) -> None:
    """Seed 910040 is a crash of the predictive teacher, 910041 an arrival: the crash is
    reflected on (memory, and a doubt about desired speeds tried on the validation seeds), and
    the loop-off teacher is the predictive one with its defaults and no memory."""
    from telldrive.teachers.predictive import PredictiveTeacher

    config = LoopConfig(
        scenario="intersection",
        episodes=2,
        validation_episodes=2,
        reflect_seed=910040,
        validation_seed=910041,
        memory_capacity=20,
        teacher="predictive",
        line_steps=(1,),
    )
    loop = TeacherLoop(config, tmp_path)
    try:
        teacher = loop.teacher()
        assert isinstance(teacher, PredictiveTeacher) and teacher.memory is loop.store
        summary = loop.run_round(log=lambda s: None)
        assert summary["driven"]["crash"] == 1
        kinds = [x.kind for x in loop.state.lessons]
        assert "memory" in kinds and "constraint" in kinds, loop.state.lessons
        constraint = next(x for x in loop.state.lessons if x.kind == "constraint")
        # the crash's reflection finds the model's assumed desired speeds let it through
        assert "[param predict_speed_spread = 0.5 (was 0)" in constraint.text
    finally:
        loop.close()
    off = TeacherLoop(
        LoopConfig(scenario="intersection", teacher="predictive", closed=False), tmp_path / "off"
    )
    try:
        t = off.teacher()
        assert isinstance(t, PredictiveTeacher) and t.memory is None and t.margin_m == 1.0
    finally:
        off.close()


def test_an_undecided_constraint_is_validated_on_more_seeds(tmp_path: Path) -> None:
    # The validation driving is replaced by outcomes by seed (a unit test of the staging
    # logic; the driving itself is tested above): the teacher as it stands fails every tenth
    # seed; the trial breaks one seed and fixes one in the first 100 (undecided: +0 with
    # changes), then fixes every failure after them.
    config = LoopConfig(
        scenario="intersection", validation_episodes=100, validation_stages=(200, 400)
    )
    loop = TeacherLoop(config, tmp_path)
    asked: list[int] = []

    def outcome(params: RuleParams | None, k: int) -> Outcome:
        fails = k % 10 == 0
        if params is not None and params != DEFAULT_PARAMS:  # the trial
            fails = (fails and k != 0) or k == 5 if k < 100 else False
        return Outcome(config.validation_seed + k, not fails, fails, 10)

    def validate(params: RuleParams | None = None, n: int | None = None, done=None) -> list:
        n = n or config.validation_episodes
        asked.append(n)
        have = list(done or [])
        return have + [outcome(params, k) for k in range(len(have), n)]

    loop.validate = validate  # type: ignore[method-assign]
    rnd_log: list[str] = []
    from telldrive.teachers.loop import _Round

    rnd = _Round(0, [], {"updates": []}, rnd_log.append)
    lesson = ParamLesson(
        scenario="intersection",
        param="predict_margin_m",
        value=1.5,
        previous=DEFAULT_PARAMS.predict_margin_m,
        reason="test",
        round=0,
    )
    try:
        baseline = loop._baseline()
        trial = validate(lesson.apply(DEFAULT_PARAMS))
        diff, ci = paired(trial, baseline)
        assert diff == 0 and ci[0] < 0 < ci[1]
        _, new, diff, ci = loop._staged(rnd, lesson, trial, diff, ci, baseline)
        # decided at 200 seeds (significantly better there), never driven on 400
        assert len(new) == 200 and 400 not in asked
        assert diff == pytest.approx(10 / 200) and ci[0] > 0
        assert len(loop.state.validation or []) == 200  # the baseline was extended, not redriven
        assert "undecided -> 200 seeds" in rnd_log[0]
        # A trial that changes nothing, or is worse, is decided where it stands.
        same = validate()
        assert len(loop._staged(rnd, lesson, same, 0.0, (0.0, 0.0), baseline)[1]) == 100
        worse = [Outcome(o.seed, False, True, o.steps) for o in baseline]
        d, c = paired(worse, baseline)
        assert len(loop._staged(rnd, lesson, worse, d, c, baseline)[1]) == 100
    finally:
        loop.close()
    with pytest.raises(ValueError, match="validation_stages"):
        LoopConfig(scenario="intersection", validation_episodes=100, validation_stages=(50,))
