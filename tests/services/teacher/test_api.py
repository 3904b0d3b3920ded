"""The teacher's REST API on the rule backend: advise, prompt, reflect, healthz, metrics."""

from __future__ import annotations

import json
from typing import Any

from telldrive.schemas import Advice, Scene
from telldrive.teachers import RuleTeacher
from tests.services.teacher.conftest import TOKEN
from tests.services.teacher.helpers import AppServer, all_scenes, load_scene, metric


def scene_json(scene: Scene) -> Any:
    return json.loads(scene.model_dump_json())


def test_advise_one_scene_gives_the_rule_teachers_decision(make_client: Any, scene: Scene) -> None:
    r = make_client().post("/advise", json={"scene": scene_json(scene)})
    assert r.status_code == 200
    (advice,) = [Advice.model_validate(a) for a in r.json()["advice"]]
    assert advice.source == "rule"
    assert advice.action == RuleTeacher().advise_one(scene).action
    assert advice.latency_ms > 0


def test_advise_a_batch_keeps_order_across_scenarios(make_client: Any) -> None:
    scenes = list(all_scenes().values())
    r = make_client().post("/advise", json={"scenes": [scene_json(s) for s in scenes]})
    advice = [Advice.model_validate(a) for a in r.json()["advice"]]
    assert [a.action for a in advice] == [a.action for a in RuleTeacher().advise(scenes)]
    assert all(a.action in s.available_actions for a, s in zip(advice, scenes, strict=True))


def test_bad_advise_bodies_are_4xx_with_a_message(make_client: Any, scene: Scene) -> None:
    client = make_client()
    both = {"scene": scene_json(scene), "scenes": [scene_json(scene)]}
    bad_scene = {**scene_json(scene), "available_actions": ["fly"]}
    for body in ({}, both, {"scenes": []}, {"scene": bad_scene}):
        r = client.post("/advise", json=body)
        assert r.status_code == 422, body
        assert r.json()["message"]
    r = client.post("/advise", content=b"not json", headers={"content-type": "application/json"})
    assert r.status_code == 422


def test_healthz_and_metrics_count_advice_by_source(make_client: Any, scene: Scene) -> None:
    client = make_client()
    client.post("/advise", json={"scenes": [scene_json(scene)] * 3})
    health = client.get("/healthz").json()
    assert health["status"] == "ok" and health["backend"] == "rule"
    text = client.get("/metrics").text
    assert metric(text, "telldrive_teacher_advice_total", source="rule") == 3


def test_prompt_endpoint_shows_the_messages(make_client: Any, scene: Scene) -> None:
    body = make_client().post("/prompt", json=scene_json(scene)).json()
    assert body["prompt_version"] == "v1"
    assert body["messages"][0]["role"] == "system"
    assert "## TTCP per vehicle" in body["messages"][-1]["content"]


def crash_episode(scenario: str = "intersection") -> dict[str, Any]:
    s = scene_json(load_scene(scenario))
    n = 4
    return {
        "scenario": scenario,
        "scenes": [s] * n,
        "actions": ["speed_up"] * n,
        "rewards": [0.1, 0.1, 0.1, -1.0],
        "infractions": [False, False, False, True],
        "seed": 7,
        "episode": 3,
    }


def test_reflect_needs_the_token(make_client: Any, memory_server: AppServer) -> None:
    client = make_client(api_token=TOKEN, memory_url=memory_server.url)
    assert client.post("/reflect", json=crash_episode()).status_code == 401
    wrong = {"Authorization": "Bearer nope"}
    assert client.post("/reflect", json=crash_episode(), headers=wrong).status_code == 401


def test_reflection_writes_lessons_that_appear_in_the_next_prompt(
    make_client: Any, memory_server: AppServer
) -> None:
    client = make_client(memory_url=memory_server.url)
    scene = scene_json(load_scene("intersection"))
    before = client.post("/prompt", json=scene).json()["messages"][-1]["content"]
    assert "- none yet" in before

    r = client.post("/reflect", json=crash_episode())
    assert r.status_code == 200, r.text
    out = r.json()
    assert out["flagged"] and out["segment"] == [0, 3] and out["max_omega"] == 10.0
    assert out["source"] == "rule"
    kinds = {x["kind"] for x in out["lessons"]}
    assert kinds == {"constraint", "prompt", "policy"}
    constraint = next(x["text"] for x in out["lessons"] if x["kind"] == "constraint")
    assert "TTCP is under 4 s" in constraint  # tau_min 2.4 s at the mistake

    after = client.post("/prompt", json=scene).json()["messages"]
    assert f"[constraint] {constraint}" in after[-1]["content"]
    # the corrected record is retrieved as a few-shot, with the corrected action
    shots = [m["content"] for m in after if m["role"] == "assistant"]
    assert shots and all('"action": "speed_up"' not in s for s in shots)
    assert any('"action": "slow_down"' in s for s in shots)


def test_a_clean_episode_is_not_flagged(make_client: Any, memory_server: AppServer) -> None:
    episode = crash_episode("merge")  # no conflict in this scene
    episode["infractions"] = [False] * 4
    out = make_client(memory_url=memory_server.url).post("/reflect", json=episode).json()
    assert out["flagged"] is False and out["lessons"] == [] and out["max_omega"] == 0.0


def test_reflect_validates_the_episode(make_client: Any) -> None:
    episode = crash_episode()
    episode["actions"] = ["cruise"]
    r = make_client().post("/reflect", json=episode)
    assert r.status_code == 422 and "same length" in r.json()["message"]


def test_reflect_without_a_memory_service_is_503_not_500(make_client: Any) -> None:
    r = make_client().post("/reflect", json=crash_episode())
    assert r.status_code == 503 and "memory" in r.json()["message"]


def test_reflect_with_the_memory_service_down_is_503(make_client: Any) -> None:
    r = make_client(memory_url="http://127.0.0.1:9").post("/reflect", json=crash_episode())
    assert r.status_code == 503


def test_advise_on_a_scene_offering_only_turn_right_is_a_valid_advice(
    make_client: Any, scene: Scene
) -> None:
    """Regression (found by schemathesis): a merge Scene whose only action is turn_right, with no
    gaps, was a 500."""
    odd = scene.model_copy(
        update={"scenario": "merge", "available_actions": ["turn_right"], "gaps": []}
    )
    r = make_client().post("/advise", json={"scene": scene_json(odd)})
    assert r.status_code == 200, r.text
    assert r.json()["advice"][0]["action"] == "turn_right"


def test_advise_on_a_scene_with_absurd_numbers_is_a_422_naming_the_field(
    make_client: Any, scene: Scene
) -> None:
    body = scene_json(scene)
    body["ego"]["speed"] = 1e300
    r = make_client().post("/advise", json={"scene": body})
    assert r.status_code == 422, r.text
    assert "scene.ego.speed: Input should be less than or equal to 1000000" in r.json()["message"]
