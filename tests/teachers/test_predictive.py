"""The model-predictive teacher: it rebuilds the road from the Scene alone, drives an episode
that the rule teacher crashes, says which rule decided, and refuses a Scene it cannot model."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from telldrive.driving import action_index, make_env, scene_from_env
from telldrive.schemas import Scene
from telldrive.teachers.predictive import PredictiveTeacher, UnmodelledScene
from telldrive.teachers.rule import RuleTeacher

FAST = {"simulation": "fast"}


def _scene_after(seed: int, steps: int, scenario: str = "intersection") -> tuple[Any, Scene]:
    env = make_env(scenario, FAST)
    env.reset(seed=seed)
    for _ in range(steps):
        env.step(action_index(env, "cruise"))
    return env, scene_from_env(env)


def _drive(seed: int, teacher: Any) -> dict[str, bool]:
    env = make_env("intersection", FAST)
    env.reset(seed=seed)
    info: dict[str, bool] = {}
    done = False
    while not done:
        advice = teacher.advise_one(scene_from_env(env))
        _, _, terminated, truncated, info = env.step(action_index(env, advice.action))
        done = terminated or truncated
    env.close()
    return {"success": bool(info["success"]), "crashed": bool(info["crashed"])}


def test_the_model_holds_the_scenes_vehicles_where_the_scene_puts_them() -> None:
    env, scene = _scene_after(999, 3)
    model = PredictiveTeacher().model(scene)
    ego = model.vehicle
    assert np.allclose(ego.position, [scene.ego.x, scene.ego.y])
    assert ego.speed == pytest.approx(scene.ego.speed)
    others = [v for v in model.road.vehicles if v is not ego]
    assert len(others) == len(scene.vehicles)
    by_place = {(round(v.position[0], 3), round(v.position[1], 3)): v for v in others}
    for s in scene.vehicles:
        v = by_place[(round(s.x, 3), round(s.y, 3))]
        assert v.speed == pytest.approx(s.speed)
        assert f"{v.lane_index[0]}>{v.lane_index[1]}:{v.lane_index[2]}" == s.lane
        if s.destination is not None:
            assert v.route[-1][1] == s.destination
    # no traffic enters the model, and it runs on the scenario's clock
    assert model.config["spawn_probability"] == 0.0
    assert model.time == pytest.approx(scene.time)
    env.close()


def test_it_arrives_where_the_rule_teacher_crashes_and_where_it_times_out() -> None:
    # the first episodes of 999+k that the rule teacher crashes, and that it waits out
    rule = {s: _drive(s, RuleTeacher()) for s in range(999, 1010)}
    crash = next(s for s, o in rule.items() if o["crashed"])
    timeout = next(s for s, o in rule.items() if not o["success"] and not o["crashed"])
    for seed in (crash, timeout):
        assert _drive(seed, PredictiveTeacher()) == {"success": True, "crashed": False}, seed


def test_its_reasoning_states_the_rule_that_decided() -> None:
    _, scene = _scene_after(1000, 2)
    advice = PredictiveTeacher().advise_one(scene)
    assert "Rule:" in advice.reasoning and advice.reasoning.endswith(f"so {advice.action}.")
    assert advice.probabilities[advice.action] == max(advice.probabilities.values())
    assert sum(advice.probabilities.values()) == pytest.approx(1.0)


def test_elsewhere_it_is_the_rule_teacher() -> None:
    _, scene = _scene_after(0, 2, "merge")
    assert PredictiveTeacher().advise_one(scene).action == RuleTeacher().advise_one(scene).action


def test_a_lane_the_road_does_not_have_is_refused_with_its_name() -> None:
    _, scene = _scene_after(999, 1)
    bad = scene.model_copy(
        update={"vehicles": [scene.vehicles[0].model_copy(update={"lane": "x9>y9:0"})]}
    )
    with pytest.raises(UnmodelledScene, match="x9>y9"):
        PredictiveTeacher().advise_one(bad)
    with pytest.raises(ValueError, match="horizon"):
        PredictiveTeacher(horizon=0)


def test_telldrive_eval_drives_with_it_on_the_evaluated_envs_config(tmp_path: Any) -> None:
    import json

    from typer.testing import CliRunner

    from telldrive.cli import app

    config = tmp_path / "short.json"
    config.write_text(json.dumps({"duration": 4}))
    args = ["eval", "--policy", "predictive", "--episodes", "1", "--seed", "1006", "--no-progress"]
    result = CliRunner().invoke(app, [*args, "--env-config", str(config), "--json"])
    assert result.exit_code == 0, result.output
    (report,) = json.loads(result.output)
    # 4 s are too short to arrive: the episode ends by the config's duration, without a crash
    assert report["policy"] == "predictive" and report["episodes"] == 1
    assert report["timeout_rate"] == 1.0 and report["crash_rate"] == 0.0


def test_its_search_decides_the_same_on_the_batched_and_the_fast_simulation() -> None:
    """The model runs on the batched simulator (and shares the road network between its copies,
    ``copy_env``): the same plans, node for node, as on the fast path, whose trajectories equal
    stock highway-env's."""
    batched, fast = PredictiveTeacher(), PredictiveTeacher(env_config=FAST)
    assert batched._template("intersection").config["simulation"] == "batched"
    assert fast._template("intersection").config["simulation"] == "fast"
    for seed, steps in ((1001, 2), (1003, 4), (1005, 6)):
        _, scene = _scene_after(seed, steps)
        a, b = batched.advise_one(scene), fast.advise_one(scene)
        assert (a.action, a.reasoning) == (b.action, b.reasoning), seed
    assert batched.nodes_used == fast.nodes_used > 3


@pytest.mark.parametrize("simulation", ["fast", "batched"])
def test_a_search_copy_steps_as_a_full_deep_copy_does(simulation: str) -> None:
    import copy

    from telldrive.teachers.hindsight import copy_env

    env = make_env("intersection", {"simulation": simulation})
    env.reset(seed=1002)
    base = env.unwrapped
    base.step(action_index(env, "cruise"))  # the batched simulator's caches are filled
    shared, full = copy_env(base), copy.deepcopy(base)
    assert shared.road.network is base.road.network and full.road.network is not base.road.network
    for name in ("speed_up", "cruise", "slow_down", "cruise"):
        out_s, out_f = shared.step(action_index(env, name)), full.step(action_index(env, name))
        assert out_s[1:4] == out_f[1:4] and np.array_equal(out_s[0], out_f[0])
        pos_s = [v.position.tolist() for v in shared.road.vehicles]
        assert pos_s == [v.position.tolist() for v in full.road.vehicles]
    # the original did not move
    assert [v.position.tolist() for v in base.road.vehicles] != pos_s


def test_la_ppo_trains_on_its_labels(tmp_path: Any) -> None:
    """``telldrive train --teacher predictive``: the guided states carry its advice (its
    probabilities put OTHERS_P on every other offered action), all of them answered."""
    import json

    from telldrive.rl.config import TrainConfig
    from telldrive.rl.trainer import Trainer
    from telldrive.teachers.predictive import OTHERS_P

    cfg = TrainConfig(
        scenario="intersection",
        algo="la-ppo",
        teacher="predictive",
        seed=5,
        steps=30,
        num_envs=1,
        rollout_steps=15,
        batch_size=15,
        epochs=1,
        eval_every=30,
        eval_episodes=1,
        teacher_fraction=1.0,
        env_config={"duration": 6},
    )
    trainer = Trainer(cfg, tmp_path / "run", progress=False)
    trainer.train()
    assert isinstance(trainer.teacher, PredictiveTeacher) and trainer.teacher.nodes_used > 0
    # the in-process loop's teacher: the run's memory is what it recalls from
    assert trainer.teacher.memory is not None
    probs = trainer.teacher_data.probs[: trainer.teacher_data.size]
    assert trainer.teacher_data.size == 30
    for row in probs:  # the advised action, OTHERS_P on each other offered one, 0 elsewhere
        rest = np.sort(row)[:-1]
        assert np.allclose(rest[rest > 0], OTHERS_P) and row.max() > 0.8
    log = [json.loads(x) for x in (tmp_path / "run" / "log.jsonl").read_text().splitlines()]
    assert all(r["teacher_coverage"] == 1.0 for r in log if "teacher_coverage" in r)


# -- memory and lessons (the closed loop) --------------------------------------------------


def test_memory_of_a_crash_keeps_it_from_taking_that_action_first(tmp_path: Any) -> None:
    from telldrive.memory import MemoryStore, StoreConfig
    from tests.teachers.test_learning import record

    _, scene = _scene_after(1000, 2)
    first = PredictiveTeacher().advise_one(scene).action
    store = MemoryStore(StoreConfig(db_path=str(tmp_path / "m.sqlite3"), capacity=20)).open()
    try:
        (written,) = store.add([record(scene, first, crashed=True)]).results
        advice = PredictiveTeacher(memory=store).advise_one(scene)
        assert advice.action != first
        assert f"memory #{written.id} (similarity 1.000, episode 3)" in advice.reasoning
        assert f"{first} there ended in a crash, not taken first" in advice.reasoning
        assert "Rule:" in advice.reasoning  # the rule that decided is still stated
        # a verified correction is tried first
        store.add([record(scene, "slow_down", crashed=False, source="hindsight")])
        advice = PredictiveTeacher(memory=store).advise_one(scene)
        assert advice.action == "slow_down" and "replayed in hindsight" in advice.reasoning
    finally:
        store.close()


def test_a_failing_memory_degrades_it_to_memoryless_advice_and_is_counted() -> None:
    from tests.teachers.test_learning import BrokenMemory

    _, scene = _scene_after(1000, 2)
    teacher = PredictiveTeacher(memory=BrokenMemory())
    assert teacher.advise_one(scene).action == PredictiveTeacher().advise_one(scene).action
    assert teacher.memory_errors == 1


def test_its_margin_is_a_bounded_lesson_parameter() -> None:
    from telldrive.teachers.params import DEFAULT_PARAMS, InvalidLesson, ParamLesson

    assert PredictiveTeacher().margin_m == DEFAULT_PARAMS.predict_margin_m == 1.0
    wide = ParamLesson(
        scenario="intersection", param="predict_margin_m", value=1.5, previous=1.0, reason="x"
    ).apply(DEFAULT_PARAMS)
    assert PredictiveTeacher(params=wide).margin_m == 1.5
    with pytest.raises(InvalidLesson, match="predict_margin_m"):
        DEFAULT_PARAMS.changed(predict_margin_m=9.0)


def test_how_sure_its_advice_is_is_a_bounded_parameter_a_run_can_set() -> None:
    """``teacher_params={"predict_others_p": p}``: the same choice, with p left to each other
    offered action (the target of la-ppo's KL term); a value that would not leave the choice
    the most likely is refused, naming the field."""
    from telldrive.rl.config import TrainConfig
    from telldrive.rl.teacher import make_teacher
    from telldrive.teachers.params import DEFAULT_PARAMS, InvalidLesson

    _, scene = _scene_after(1000, 2)
    sure = PredictiveTeacher().advise_one(scene)
    cfg = TrainConfig(
        scenario="intersection", teacher="predictive", teacher_params={"predict_others_p": 0.2}
    )
    teacher = make_teacher(cfg)
    assert isinstance(teacher, PredictiveTeacher)
    soft = teacher.advise_one(scene)
    assert soft.action == sure.action
    others = [a for a in scene.available_actions if a != soft.action]
    assert others and all(soft.probabilities[a] == pytest.approx(0.2) for a in others)
    assert soft.probabilities[soft.action] == pytest.approx(1 - 0.2 * len(others))
    assert all(sure.probabilities[a] == pytest.approx(0.05) for a in others)
    assert sum(soft.probabilities.values()) == pytest.approx(1.0)
    with pytest.raises(InvalidLesson, match="predict_others_p"):
        DEFAULT_PARAMS.changed(predict_others_p=0.25)  # 4 others: the choice would get 0.0


def test_its_doubt_about_desired_speeds_refuses_what_only_the_assumed_speeds_let_through() -> None:
    """Seed 910040 (the loop test's crash): the teacher's cruise at step 6 gets through its
    model as assumed, and not through the same model with every other driver's desired speed
    0.5 m/s higher and lower; reflection says so (``speeds_explain``), and the teacher with
    ``predict_speed_spread`` 0.5 does not cruise there. Its reasoning names the doubt."""
    from telldrive.teachers.loop import drive, propose_margin, speeds_explain
    from telldrive.teachers.params import DEFAULT_PARAMS, InvalidLesson

    teacher = PredictiveTeacher()
    traces: list[Any] = []
    (outcome,) = drive(teacher, "intersection", [910040], FAST, traces)
    (trace,) = traces
    assert outcome.crashed
    assert speeds_explain(trace, teacher) == (6, 0.5)
    param, sign, why = propose_margin(trace, teacher)  # type: ignore[misc]
    assert (param, sign) == ("predict_speed_spread", +1)
    assert "cruise at step 6" in why and "0.5 m/s off" in why
    assert propose_margin(trace) == ("predict_margin_m", +1, "slow_down at step 7 ended in a crash")
    scene = trace.scenes[6]
    assert teacher.advise_one(scene).action == trace.actions[6] == "cruise"
    doubt = PredictiveTeacher(params=DEFAULT_PARAMS.changed(predict_speed_spread=0.5))
    advice = doubt.advise_one(scene)
    assert advice.action != "cruise"
    assert "0.5 m/s above and below" in advice.reasoning
    with pytest.raises(InvalidLesson, match="predict_speed_spread"):
        DEFAULT_PARAMS.changed(predict_speed_spread=3.5)


def test_a_search_over_variants_finds_a_plan_only_where_every_variant_gets_through() -> None:
    from telldrive.teachers.hindsight import Budget, copy_env, search

    _, scene = _scene_after(999, 3)
    teacher = PredictiveTeacher()
    model = teacher.model(scene)
    alone = search(model, Budget(500), 8, horizon=5)
    assert alone is not None
    assert search([model, *teacher.variants(model, 0.0)], Budget(500), 8, horizon=5) == alone
    # with every other driver 3 m/s faster or slower as well, the plan gets through all three
    variants = [model, *teacher.variants(model, 3.0)]
    k = next(i for i, v in enumerate(model.road.vehicles) if v is not model.vehicle)
    assert [v.road.vehicles[k].target_speed for v in variants] == [
        model.road.vehicles[k].target_speed,
        model.road.vehicles[k].target_speed + 3.0,
        max(model.road.vehicles[k].target_speed - 3.0, 1.0),
    ]
    assert [v.vehicle.target_speed for v in variants[1:]] == [model.vehicle.target_speed] * 2
    plan = search(variants, Budget(1500), 8, horizon=5)
    assert plan is not None
    for v in variants:
        env = copy_env(v)
        for a in plan:
            _, _, terminated, truncated, info = env.step(a)
            assert not info["crashed"]
            if terminated or truncated:
                break
    with pytest.raises(ValueError, match="at least one env"):
        search([], Budget(10))
