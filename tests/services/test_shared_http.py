"""Every service answers errors in one shape and has the same two probes (services/_http/):
``{"detail": ..., "message": "one line"}`` for a 4xx, validation errors as ``{loc, msg, type}``
(a NaN in the input is a 422, never a 500); GET /healthz (200) and GET /readyz (200 or 503),
both with the shared health body and documented in the OpenAPI."""

from __future__ import annotations

import sys
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from services._http.errors import ErrorBody, clean_errors, error_body
from services._http.health import Check, Health

with warnings.catch_warnings():
    warnings.simplefilter("ignore")
    from fastapi.testclient import TestClient

FAKE_WORKER = str(Path(__file__).parent / "trainer" / "fake_worker.py")
#: A body each service refuses, with a NaN in it (JSON's NaN token, which Python's json reads).
BAD: dict[str, tuple[str, bytes]] = {
    "memory": ("/memories/search", b'{"scenario": "merge", "z": [NaN], "k": "x"}'),
    "teacher": ("/advise", b'{"scene": {"scenario": "merge", "time": NaN}}'),
    "student": ("/decide", b'{"scenario": "merge", "observation": [[NaN]], "deterministic": 2}'),
    "trainer": ("/runs", b'{"scenario": "intersection", "steps": NaN, "seed": "x"}'),
}


def _app(name: str, tmp: Path) -> Any:
    if name == "memory":
        from services.memory.app import create_app as memory
        from services.memory.settings import Settings as MemorySettings

        return memory(MemorySettings(db_path=str(tmp / "m.sqlite3"), synchronous="NORMAL"))
    if name == "teacher":
        from services.teacher.app import create_app as teacher
        from services.teacher.settings import Settings as TeacherSettings

        return teacher(TeacherSettings())
    if name == "student":
        from services.student.app import create_app as student
        from services.student.settings import Settings as StudentSettings

        return student(StudentSettings(registry=str(tmp / "registry")))
    if name == "trainer":
        from services.trainer.app import create_app as trainer
        from services.trainer.settings import Settings as TrainerSettings

        command = [sys.executable, FAKE_WORKER]
        return trainer(TrainerSettings(runs_dir=str(tmp / "runs"), worker_command=command))
    from services.dashboard.app import create_app as dashboard
    from services.dashboard.settings import Settings as DashboardSettings

    return dashboard(
        DashboardSettings(memory_url="", teacher_url="", student_url="", trainer_url="")
    )


SERVICES = ["memory", "teacher", "student", "trainer", "dashboard"]


@pytest.fixture(params=SERVICES)
def service(request: Any, tmp_path: Path) -> Iterator[tuple[str, TestClient]]:
    with TestClient(_app(request.param, tmp_path), raise_server_exceptions=False) as client:
        yield request.param, client


def test_the_probes_answer_with_the_shared_body(service: tuple[str, TestClient]) -> None:
    name, client = service
    live, ready = client.get("/healthz"), client.get("/readyz")
    assert live.status_code == 200, live.text  # alive, whatever its state
    for r in (live, ready):
        body = Health.model_validate(r.json())
        assert body.service == name and body.state
        assert body.ready == (body.status != "not_ready") == (ready.status_code == 200)
    expected = 503 if name == "student" else 200  # the student has no model yet
    assert ready.status_code == expected, ready.text
    paths = client.get("/openapi.json").json()["paths"]
    assert "503" in paths["/readyz"]["get"]["responses"]
    assert "200" in paths["/healthz"]["get"]["responses"]


def test_a_404_has_the_shared_shape(service: tuple[str, TestClient]) -> None:
    _, client = service
    r = client.get("/no/such/path")
    assert r.status_code == 404
    assert r.json() == {"detail": "Not Found", "message": "Not Found"}


@pytest.mark.parametrize("name", list(BAD))
def test_a_bad_body_is_a_422_of_the_shared_shape(name: str, tmp_path: Path) -> None:
    path, raw = BAD[name]
    with TestClient(_app(name, tmp_path), raise_server_exceptions=False) as client:
        r = client.post(path, content=raw, headers={"content-type": "application/json"})
    assert r.status_code == 422, r.text
    body = ErrorBody.model_validate(r.json())
    assert set(r.json()) == {"detail", "message"}
    assert isinstance(body.detail, list) and body.detail
    for error in body.detail:
        assert set(error) == {"loc", "msg", "type"}, error
        assert error["loc"][0] == "body" and isinstance(error["msg"], str)
    assert body.message.startswith("body.") and "\n" not in body.message


def test_union_branches_the_client_did_not_mean_are_dropped() -> None:
    raw = [
        {
            "loc": ("body", "list[MemoryCreate]"),
            "msg": "Input should be a list",
            "type": "list_type",
        },
        {
            "loc": ("body", "function-after[check(), MemoryCreate]", "z", 0),
            "msg": "bad",
            "type": "finite_number",
        },
    ]
    assert clean_errors(raw) == [{"loc": ["body", "z", 0], "msg": "bad", "type": "finite_number"}]


def test_an_error_body_is_always_json() -> None:
    body = error_body({"value": float("nan"), "at": Path("/x")}, "line one\nline two")
    assert body == {"detail": {"value": "nan", "at": "/x"}, "message": "line one line two"}


def test_health_build_says_ready_degraded_or_not() -> None:
    need, optional = Check(ok=True, detail="fine"), Check(ok=False, detail="gone", required=False)
    h = Health.build("x", {"a": need, "b": optional}, "all good")
    assert (h.status, h.ready, h.degraded, h.state) == (
        "degraded",
        True,
        ["b"],
        "degraded: b: gone",
    )
    h = Health.build("x", {"a": Check(ok=False, detail="no model yet")}, "all good")
    assert (h.status, h.ready, h.state) == ("not_ready", False, "no model yet")
    assert Health.build("x", {"a": need}, "all good").status == "ok"


def test_an_unexpected_error_is_a_500_in_the_same_shape(tmp_path: Path) -> None:
    """A bug still answers the shared body (and no internals), not Starlette's plain text."""
    from fastapi import FastAPI

    from services._http.errors import install

    app = FastAPI()
    install(app)

    @app.get("/boom")
    def boom() -> None:
        raise RuntimeError("secret internals")

    with TestClient(app, raise_server_exceptions=False) as c:
        r = c.get("/boom")
    assert r.status_code == 500
    body = ErrorBody.model_validate(r.json())
    assert "RuntimeError" in body.message and "secret" not in r.text
