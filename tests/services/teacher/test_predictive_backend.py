"""The teacher service's predictive backend, over real HTTP (uvicorn, the memory service): the
intersection's scenes are searched by the model-predictive expert, which learns from the
memory service as the rule backend does; other scenarios get the rule teacher; a Scene the model
cannot rebuild is a 422 naming the lane; /healthz and /metrics say which teacher answered;
its model assumes the traffic that ``TELLDRIVE_TEACHER_ENV_CONFIG`` names."""

from __future__ import annotations

import json
from typing import Any

import httpx
import pytest
from pydantic import ValidationError

from services.teacher.app import create_app
from services.teacher.settings import Settings
from telldrive.driving import action_index, make_env, scene_from_env
from telldrive.schemas import Advice, Scene
from telldrive.teachers.predictive import PredictiveTeacher
from tests.services.teacher.helpers import AppServer, get_metrics, metric, remember_crash, serve


def _scene(scenario: str, seed: int, steps: int) -> Scene:
    env = make_env(scenario, {})
    env.reset(seed=seed)
    for _ in range(steps):
        env.step(action_index(env, "cruise"))
    scene = scene_from_env(env)
    env.close()
    return scene


def _advise(url: str, scene: Scene) -> httpx.Response:
    body = {"scene": json.loads(scene.model_dump_json())}
    return httpx.post(f"{url}/advise", json=body, timeout=60)


def test_the_predictive_backend_searches_learns_from_memory_and_says_so(
    memory_server: AppServer,
) -> None:
    scene = _scene("intersection", 1000, 2)
    usual = PredictiveTeacher().advise_one(scene).action
    settings = Settings(backend="predictive", memory_url=memory_server.url, retry_base_s=0.01)
    with serve(create_app(settings)) as teacher:
        first = _advise(teacher.url, scene)
        assert first.status_code == 200, first.text
        advice = Advice.model_validate(first.json()["advice"][0])
        assert advice.source == "predictive" and advice.action == usual
        assert "Rule:" in advice.reasoning
        # the same scene once crashed with that action: not taken first
        remember_crash(memory_server.url, scene, usual)
        again = Advice.model_validate(_advise(teacher.url, scene).json()["advice"][0])
        assert again.action != usual and "ended in a crash, not taken first" in again.reasoning
        # merge is not searched: the rule teacher answers
        merge = Advice.model_validate(
            _advise(teacher.url, _scene("merge", 0, 2)).json()["advice"][0]
        )
        assert merge.source == "rule"
        # a lane the road does not have
        bad = scene.model_copy(
            update={"vehicles": [scene.vehicles[0].model_copy(update={"lane": "x9>y9:0"})]}
        )
        refused = _advise(teacher.url, bad)
        assert refused.status_code == 422 and "x9>y9" in refused.text
        health: dict[str, Any] = httpx.get(f"{teacher.url}/healthz").json()
        assert health["backend"] == "predictive"
        text = get_metrics(teacher.url)
        assert metric(text, "telldrive_teacher_advice_total", source="predictive") == 2
        assert metric(text, "telldrive_teacher_advice_total", source="rule") == 1


def test_the_predictive_backend_models_the_traffic_it_is_told_it_advises_in(
    monkeypatch: Any,
) -> None:
    # slower crossing traffic than the scenario's default (8 m/s): a Scene does not say so
    slow = {"traffic": {"mean_speed": 4.0, "speed_std": 0.5}}
    told = PredictiveTeacher(env_config=slow)
    env = make_env("intersection", slow)
    env.reset(seed=1000)
    for _ in range(2):
        env.step(action_index(env, told.advise_one(scene_from_env(env)).action))
    scene = scene_from_env(env)
    env.close()
    expected = told.advise_one(scene).action
    assert PredictiveTeacher().advise_one(scene).action != expected  # the default model differs
    monkeypatch.setenv("TELLDRIVE_TEACHER_ENV_CONFIG", json.dumps({"intersection": slow}))
    settings = Settings(backend="predictive")
    with serve(create_app(settings)) as teacher:
        reply = _advise(teacher.url, scene)
        assert reply.status_code == 200, reply.text
        assert Advice.model_validate(reply.json()["advice"][0]).action == expected


def test_an_env_config_that_does_not_validate_is_refused_naming_it(monkeypatch: Any) -> None:
    monkeypatch.setenv("TELLDRIVE_TEACHER_ENV_CONFIG", '{"intersection": {"trafic": {}}}')
    with pytest.raises(ValidationError, match=r"env_config(.|\n)*intersection(.|\n)*trafic"):
        Settings(backend="predictive")
    monkeypatch.setenv("TELLDRIVE_TEACHER_ENV_CONFIG", '{"roundabout": {}}')
    with pytest.raises(ValidationError, match="env_config"):
        Settings(backend="predictive")
