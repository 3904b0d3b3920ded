"""The teacher service's rule backend learns from the memory service, over real HTTP: a crash in a
similar scene is not repeated, a constraint lesson sets a rule parameter, a bad lesson is
refused, and a memory service that is down degrades to memory-less advice, counted."""

from __future__ import annotations

import json
from typing import Any

import httpx

from telldrive.schemas import Advice, Scene
from telldrive.teachers import RuleTeacher
from telldrive.teachers.params import ParamLesson
from tests.services.teacher.helpers import AppServer, load_scene, metric, remember_crash
from tests.teachers.test_learning import waiting_scene


def advise(client: Any, scene: Scene) -> Advice:
    r = client.post("/advise", json={"scene": json.loads(scene.model_dump_json())})
    assert r.status_code == 200, r.text
    return Advice.model_validate(r.json()["advice"][0])


def test_a_crash_stored_in_memory_is_not_repeated(
    make_client: Any, memory_server: AppServer
) -> None:
    scene = load_scene("highway")
    usual = RuleTeacher().advise_one(scene).action
    remember_crash(memory_server.url, scene, usual)
    advice = advise(make_client(memory_url=memory_server.url), scene)
    assert advice.source == "rule" and advice.action != usual
    assert f"memory: {usual} is not repeated" in advice.reasoning
    # Off by setting: the rules alone.
    off = make_client(memory_url=memory_server.url, rule_memory=False)
    assert advise(off, scene).action == usual


def test_a_constraint_lesson_sets_the_rule_teachers_parameter(
    make_client: Any, memory_server: AppServer
) -> None:
    scene = waiting_scene().model_copy(update={"scenario": "intersection"})
    client = make_client(memory_url=memory_server.url, lessons_ttl_s=0.0)
    assert advise(client, scene).action != "speed_up"
    lesson = ParamLesson(
        scenario="intersection", param="yield_speed", value=1.5, previous=0.0,
        reason="Waited for a crawling vehicle that yields.", round=1, episode=9,
    )  # fmt: skip
    body = {"scenario": "intersection", "kind": "constraint", "text": lesson.text()}
    r = httpx.post(f"{memory_server.url}/lessons", json=body)
    assert r.status_code in (200, 201), r.text
    advice = advise(client, scene)
    assert advice.action == "speed_up"
    assert "yield_speed = 1.5" in advice.reasoning
    assert f"lesson #{r.json()['id']}" in advice.reasoning


def test_a_lesson_with_a_bad_parameter_is_refused_with_a_message(memory_server: AppServer) -> None:
    for text, why in (
        ("x [param speed_limit = 3 (was 2)]", "unknown rule parameter 'speed_limit'"),
        ("x [param buffer_s = 7 (was 0.3)]", "buffer_s"),
    ):
        body = {"scenario": "merge", "kind": "constraint", "text": text}
        r = httpx.post(f"{memory_server.url}/lessons", json=body)
        assert r.status_code == 422, r.text
        assert why in r.json()["message"]
    listed = httpx.get(f"{memory_server.url}/lessons", params={"scenario": "merge"}).json()
    assert listed == []  # nothing was stored


def test_a_memory_service_that_is_down_degrades_to_memoryless_advice(make_client: Any) -> None:
    scene = load_scene("merge")
    client = make_client(memory_url="http://127.0.0.1:9", memory_timeout_s=0.5)
    advice = advise(client, scene)
    assert advice.action == RuleTeacher().advise_one(scene).action
    assert metric(client.get("/metrics").text, "telldrive_teacher_retrieval_errors_total") >= 1
