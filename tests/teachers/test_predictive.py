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
