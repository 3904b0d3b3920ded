"""The teacher's /healthz and /readyz: the backend (rule: always ready; an LLM endpoint over real
HTTP: ready while it answers, logged and counted when it fails), and the memory service it
advises without (degraded)."""

from __future__ import annotations

import json
import logging
from typing import Any

from telldrive.schemas import Scene
from tests.services.teacher.helpers import AppServer, FakeLLM, Planned, free_port, metric

LOGGER = "telldrive.teacher"


def _advise(client: Any, scene: Scene) -> str:
    r = client.post("/advise", json={"scene": json.loads(scene.model_dump_json())})
    assert r.status_code == 200, r.text
    return str(r.json()["advice"][0]["source"])


def _warnings(caplog: Any) -> list[str]:
    return [
        r.getMessage()
        for r in caplog.records
        if r.name == LOGGER and r.levelno == logging.WARNING and "LLM endpoint" in r.getMessage()
    ]


def test_the_rule_backend_is_always_ready(make_client: Any) -> None:
    client = make_client()
    for path in ("/healthz", "/readyz"):
        r = client.get(path)
        assert r.status_code == 200, r.text
        body = r.json()
        assert (body["service"], body["status"], body["ready"]) == ("teacher", "ok", True)
        assert body["degraded"] == [] and body["checks"]["backend"]["ok"] is True
        assert body["backend"] == "rule" and body["llm"] is None
    assert metric(client.get("/metrics").text, "telldrive_teacher_backend_ready") == 1


def test_an_unreachable_llm_is_not_ready_logged_once_and_counted(
    make_client: Any, scene: Scene, caplog: Any
) -> None:
    url = f"http://127.0.0.1:{free_port()}/v1"
    client = make_client(backend="openai", openai_base_url=url, max_retries=0)
    live = client.get("/healthz")
    assert live.status_code == 200 and live.json()["llm"]["state"] == "unknown"
    with caplog.at_level(logging.WARNING, logger=LOGGER):
        r = client.get("/readyz")  # probes the endpoint: refused
        assert r.status_code == 503, r.text
        body = r.json()
        assert body["status"] == "not_ready" and body["llm"]["state"] == "failing"
        assert url in body["state"] and "connection" in body["state"]
        assert [_advise(client, scene) for _ in range(3)] == ["fallback"] * 3
        assert client.get("/readyz").status_code == 503
    live = client.get("/healthz")
    assert live.status_code == 200 and live.json()["ready"] is False  # alive, not ready
    logged = _warnings(caplog)
    assert len(logged) == 1, logged  # the first failure, not every one
    assert url in logged[0] and "connection" in logged[0]
    text = client.get("/metrics").text
    assert metric(text, "telldrive_teacher_backend_ready") == 0
    assert metric(text, "telldrive_teacher_backend_errors_total", cause="connection") >= 4
    assert metric(text, "telldrive_teacher_fallbacks_total", cause="connection") == 3
    assert metric(text, "telldrive_teacher_backend_state_changes_total", state="failing") == 1
    openapi = client.get("/openapi.json").json()["paths"]
    assert "503" in openapi["/readyz"]["get"]["responses"]
    assert "200" in openapi["/healthz"]["get"]["responses"]


def test_every_change_of_the_llm_state_is_logged(
    make_client: Any, fake_llm: tuple[FakeLLM, AppServer], scene: Scene, caplog: Any
) -> None:
    llm, server = fake_llm
    url = f"{server.url}/v1"
    client = make_client(
        backend="openai", openai_base_url=url, max_retries=0, probe_interval_s=3600
    )
    # no GET /models on this server (404): it answers all the same
    assert client.get("/readyz").status_code == 200
    with caplog.at_level(logging.WARNING, logger=LOGGER):
        llm.default = Planned(status=500)
        assert _advise(client, scene) == "fallback"
        assert _advise(client, scene) == "fallback"
        failing = client.get("/readyz")
        assert failing.status_code == 503 and "server_error" in failing.json()["state"]
        llm.default = Planned(content="Decision: slow_down")
        assert _advise(client, scene) == "llm"
        assert client.get("/readyz").status_code == 200
    logged = _warnings(caplog)
    assert len(logged) == 2, logged  # ok -> failing, failing -> ok
    assert "failing" in logged[0] and url in logged[0] and "server_error" in logged[0]
    assert "answers again" in logged[1] and url in logged[1]
    text = client.get("/metrics").text
    assert metric(text, "telldrive_teacher_backend_ready") == 1
    assert metric(text, "telldrive_teacher_backend_errors_total", cause="server_error") == 2


def test_an_unreachable_memory_leaves_the_teacher_ready_and_degraded(
    make_client: Any, memory_server: AppServer, scene: Scene
) -> None:
    down = make_client(memory_url=f"http://127.0.0.1:{free_port()}", memory_timeout_s=0.5)
    r = down.get("/readyz")
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["status"] == "degraded" and body["ready"] is True
    assert body["degraded"] == ["memory"] and "unreachable" in body["state"]
    assert _advise(down, scene) == "rule"  # it still advises
    assert down.get("/healthz").json()["degraded"] == ["memory"]  # what the probe found
    up = make_client(memory_url=memory_server.url)
    body = up.get("/readyz").json()
    assert body["status"] == "ok" and body["degraded"] == []
    assert body["checks"]["memory"]["ok"] is True


def test_a_request_the_llm_refuses_is_no_endpoint_failure(
    make_client: Any, fake_llm: tuple[FakeLLM, AppServer], scene: Scene, caplog: Any
) -> None:
    llm, server = fake_llm
    client = make_client(backend="openai", openai_base_url=f"{server.url}/v1", max_retries=0)
    with caplog.at_level(logging.WARNING, logger=LOGGER):
        llm.default = Planned(status=400)  # this one request (a prompt too long, say)
        assert _advise(client, scene) == "fallback"
        assert client.get("/readyz").status_code == 200  # the endpoint answered
    assert _warnings(caplog) == []
