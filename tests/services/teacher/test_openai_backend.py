"""The openai backend over real HTTP against a fake OpenAI-compatible server: good replies,
slow ones, 429 with Retry-After, 500s and a refused connection; the cache."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

from telldrive.schemas import Advice, Scene
from tests.services.teacher.helpers import AppServer, FakeLLM, Planned, free_port, metric

REPLIES = json.loads(
    (Path(__file__).resolve().parents[2] / "teachers" / "fixtures" / "llm_replies.json").read_text()
)["replies"]
GOOD = REPLIES[0]["reply"]  # CoT prose, then {"action": "slow_down", ...}


def advise(client: Any, scene: Scene) -> Advice:
    r = client.post("/advise", json={"scene": json.loads(scene.model_dump_json())})
    assert r.status_code == 200, r.text
    return Advice.model_validate(r.json()["advice"][0])


def test_llm_advice_carries_reasoning_and_prompt_version(
    llm_client: Any, llm: FakeLLM, scene: Scene
) -> None:
    llm.default = Planned(content=GOOD)
    advice = advise(llm_client, scene)
    assert (advice.source, advice.action, advice.prompt_version) == ("llm", "slow_down", "v1")
    assert "Collision severity" in advice.reasoning
    sent = llm.requests[0]
    assert sent["model"] == "gpt-4o-mini" and sent["temperature"] == 0.0
    assert sent["messages"][0]["role"] == "system"


def test_same_scene_again_is_served_from_the_cache(
    llm_client: Any, llm: FakeLLM, scene: Scene
) -> None:
    llm.default = Planned(content=GOOD)
    first, second = advise(llm_client, scene), advise(llm_client, scene)
    assert (first.source, second.source) == ("llm", "cache")
    assert second.action == first.action and len(llm.requests) == 1


def test_429_is_retried_after_retry_after(llm_client: Any, llm: FakeLLM, scene: Scene) -> None:
    llm.script = [Planned(status=429, headers={"Retry-After": "0.3"})]
    llm.default = Planned(content=GOOD)
    advice = advise(llm_client, scene)
    assert advice.source == "llm"
    assert len(llm.times) == 2 and llm.times[1] - llm.times[0] >= 0.29


def test_slow_llm_times_out_into_a_counted_fallback(
    make_client: Any, fake_llm: tuple[FakeLLM, AppServer], scene: Scene
) -> None:
    llm, server = fake_llm
    llm.default = Planned(content=GOOD, delay_s=1.0)
    client = make_client(
        backend="openai", openai_base_url=f"{server.url}/v1", timeout_s=0.2, max_retries=1
    )
    t0 = time.monotonic()
    advice = advise(client, scene)
    assert advice.source == "fallback" and advice.detail.startswith("timeout")
    assert advice.action in scene.available_actions
    assert time.monotonic() - t0 < 1.5
    assert metric(client.get("/metrics").text, "telldrive_teacher_fallbacks_total", cause="timeout")


def test_persistent_500_falls_back_after_the_retries(
    llm_client: Any, llm: FakeLLM, scene: Scene
) -> None:
    llm.default = Planned(status=500)
    advice = advise(llm_client, scene)
    assert advice.source == "fallback" and advice.detail.startswith("server_error")
    assert len(llm.requests) == 3  # max_retries = 2
    text = llm_client.get("/metrics").text
    assert metric(text, "telldrive_teacher_fallbacks_total", cause="server_error") == 1


def test_one_500_then_success_is_not_a_fallback(
    llm_client: Any, llm: FakeLLM, scene: Scene
) -> None:
    llm.script = [Planned(status=503)]
    llm.default = Planned(content=GOOD)
    assert advise(llm_client, scene).source == "llm"


def test_refused_connection_is_a_fallback_for_every_scene_of_a_batch(
    make_client: Any, scene: Scene
) -> None:
    client = make_client(
        backend="openai", openai_base_url=f"http://127.0.0.1:{free_port()}/v1", max_retries=1
    )
    body = {"scenes": [json.loads(scene.model_dump_json())] * 5}
    r = client.post("/advise", json=body)
    assert r.status_code == 200
    advice = [Advice.model_validate(a) for a in r.json()["advice"]]
    assert len(advice) == 5
    assert all(a.source == "fallback" and a.detail.startswith("connection") for a in advice)
    text = client.get("/metrics").text
    assert metric(text, "telldrive_teacher_fallbacks_total", cause="connection") == 5


def test_a_garbage_reply_is_repaired_once(llm_client: Any, llm: FakeLLM, scene: Scene) -> None:
    llm.script = [Planned(content="I cannot decide that.")]
    llm.default = Planned(content='{"action": "cruise"}')
    advice = advise(llm_client, scene)
    assert (advice.source, advice.action) == ("llm", "cruise")
    assert len(llm.requests) == 2
    assert llm.requests[1]["messages"][-2] == {
        "role": "assistant",
        "content": "I cannot decide that.",
    }


def test_reflection_through_the_llm_is_validated_and_written(
    make_client: Any, fake_llm: tuple[FakeLLM, AppServer], memory_server: AppServer, scene: Scene
) -> None:
    llm, server = fake_llm
    verdict = {
        "analysis": "At step 2 the ego vehicle accelerated although vehicle 4 arrived first.",
        "delta_policy": "Yield to crossing traffic that arrives first.",
        "delta_prompt": "Compare delta TTCP before accelerating into the junction.",
        "delta_constraint": "Do not speed_up when a crossing car's delta TTCP is below 0 s.",
        "corrections": [
            {"step": 2, "action": "slow_down", "reason": "vehicle 4 arrives first"},
            {"step": 2, "action": "turn_left", "reason": "not available: dropped"},
            {"step": 99, "action": "slow_down", "reason": "outside the segment: dropped"},
        ],
    }
    llm.default = Planned(content="Analysis: the ego vehicle misjudged.\n" + json.dumps(verdict))
    client = make_client(
        backend="openai", openai_base_url=f"{server.url}/v1", memory_url=memory_server.url
    )
    s = json.loads(scene.model_dump_json())
    episode = {
        "scenario": "intersection",
        "scenes": [s] * 3,
        "actions": ["speed_up"] * 3,
        "rewards": [0.0, 0.0, -1.0],
        "infractions": [False, False, True],
    }
    out = client.post("/reflect", json=episode).json()
    assert out["source"] == "llm"
    assert [c["step"] for c in out["reflection"]["corrections"]] == [2]
    assert {x["text"] for x in out["lessons"]} >= {verdict["delta_constraint"]}
    assert len(out["memory_ids"]) == 1
