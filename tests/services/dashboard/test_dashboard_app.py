"""The dashboard app against fake upstream services (httpx.MockTransport, real metric texts)."""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import httpx
import pytest
from fastapi.testclient import TestClient
from prometheus_client import generate_latest

from services._http.health import Health
from services.dashboard.app import create_app
from services.dashboard.promtext import Histogram, Samples
from services.dashboard.scraper import classify
from services.dashboard.settings import Settings
from services.dashboard.training import LocalRuns, curves
from services.memory.metrics import MemoryMetrics
from services.student.metrics import StudentMetrics
from services.teacher.metrics import TeacherMetrics
from telldrive.schemas import Progress, RunRequest, RunView

Handler = Callable[[httpx.Request], httpx.Response]


def _health(state: str, degraded: tuple[str, ...] = (), ready: bool = True) -> dict[str, Any]:
    """A probe's body as every service writes it."""
    status = "degraded" if degraded else "ok" if ready else "not_ready"
    body = Health(service="s", status=status, ready=ready, state=state, degraded=list(degraded))
    return body.model_dump(mode="json")


def _run_view(run_id: str, out: str, progress: dict[str, Any] | None = None) -> dict[str, Any]:
    """A trainer GET /runs item (RunView) as the trainer service writes it."""
    view = RunView(
        id=run_id,
        status="running",
        request=RunRequest(scenario="merge"),
        out=out,
        created_at=0.0,
        progress=Progress.model_validate(progress) if progress is not None else None,
    )
    return view.model_dump(mode="json")


def _stack(trainer: Handler | None = None) -> tuple[Handler, dict[str, Any]]:
    """memory up, teacher degraded (ready, memory listed), student not ready (/healthz 200,
    /readyz 503), trainer as given (default: down)."""
    mem, tea, stu = MemoryMetrics(), TeacherMetrics(), StudentMetrics()
    mem.set_counts({"intersection": 7, "merge": 2})
    tea.fallbacks.labels(cause="timeout").inc(3)
    tea.fallbacks.labels(cause="parse").inc()
    tea.advice.labels(source="rule").inc(4)
    for _ in range(4):
        tea.advise_seconds.observe(0.02)

    def handler(request: httpx.Request) -> httpx.Response:
        host, path = request.url.host, request.url.path
        if host == "trainer":
            if trainer is None:
                raise httpx.ConnectError("refused", request=request)
            return trainer(request)
        if host == "student":
            # traffic arrives between scrapes
            for _ in range(10):
                stu.decisions.record("decide", "intersection", "1", 1, 0.0002)
            stu.version.labels(scenario="intersection").set(1)
        if path == "/healthz":
            return httpx.Response(200, json=_health("alive"))
        if path == "/readyz":
            if host == "student":
                return httpx.Response(503, json=_health("no model yet", ready=False))
            degraded = ("memory",) if host == "teacher" else ()
            return httpx.Response(200, json=_health("x", degraded))
        if path == "/metrics":
            services: dict[str, Any] = {"memory": mem, "teacher": tea, "student": stu}
            reg = services[host].registry
            return httpx.Response(200, content=generate_latest(reg))
        return httpx.Response(404)

    return handler, {"memory": mem, "teacher": tea, "student": stu}


def _settings(**kw: Any) -> Settings:
    base = dict(
        memory_url="http://memory",
        teacher_url="http://teacher",
        student_url="http://student",
        trainer_url="http://trainer",
        scrape_interval_s=0.02,
    )
    return Settings(**{**base, **kw})


def _wait(client: TestClient, points: int = 3) -> dict[str, Any]:
    deadline = time.monotonic() + 10
    while True:
        body = client.get("/api/overview").json()
        if len(body["history"]) >= points:
            return body
        assert time.monotonic() < deadline, body
        time.sleep(0.02)


def test_histogram_quantiles_follow_promql() -> None:
    h = Histogram(((0.1, 5.0), (0.2, 10.0), (math.inf, 10.0)), 10.0, 1.2)
    assert h.quantile(0.5) == pytest.approx(0.1)
    assert h.quantile(0.75) == pytest.approx(0.15)
    assert h.mean() == pytest.approx(0.12)
    assert Histogram().quantile(0.5) is None
    beyond = Histogram(((0.1, 0.0), (math.inf, 4.0)), 4.0, 9.0)
    assert beyond.quantile(0.9) == pytest.approx(0.1)
    earlier = Histogram(((0.1, 5.0), (0.2, 5.0), (math.inf, 5.0)), 5.0, 0.4)
    assert h.minus(earlier).buckets == ((0.1, 0.0), (0.2, 5.0), (math.inf, 5.0))
    assert earlier.minus(h) is earlier  # counts went down: a restart, all of it is new


def test_samples_read_real_service_metrics() -> None:
    stu = StudentMetrics()
    for scenario, version in (("intersection", "1"), ("merge", "2")):
        stu.decisions.record("decide", scenario, version, 3, 0.0004)
    s = Samples.parse(generate_latest(stu.registry).decode())
    assert s.by("telldrive_student_decisions_total", "scenario") == {
        "intersection": 3.0,
        "merge": 3.0,
    }
    h = s.histogram("telldrive_student_decide_seconds")
    assert h.count == 2 and 0.00025 < (h.quantile(0.5) or 0) <= 0.0005
    assert s.histogram("telldrive_student_decide_seconds", scenario="merge").count == 1


def test_overview_shows_health_metrics_and_history() -> None:
    handler, _ = _stack()
    app = create_app(_settings(), transport=httpx.MockTransport(handler))
    with TestClient(app) as client:
        body = _wait(client)
        health = {s["name"]: s for s in body["services"]}
        assert [s["name"] for s in body["services"]] == ["memory", "teacher", "student", "trainer"]
        assert health["memory"]["status"] == "up" and health["memory"]["http_status"] == 200
        assert health["teacher"]["status"] == "degraded"
        assert health["teacher"]["degraded"] == ["memory"]
        assert health["student"]["status"] == "not_ready"
        assert health["student"]["http_status"] == 503
        assert health["student"]["state"] == "no model yet"
        assert (
            health["trainer"]["status"] == "down" and health["trainer"]["error"] == "ConnectError"
        )
        assert body["memory"]["records"] == {"intersection": 7.0, "merge": 2.0}
        assert body["memory"]["records_total"] == 9
        assert body["teacher"]["fallbacks"] == {"timeout": 3.0, "parse": 1.0}
        assert body["teacher"]["latency"]["count"] == 4
        assert body["student"]["versions"] == {"intersection": 1.0}
        last = body["history"][-1]
        assert last["student_rps"] > 0 and 0.1 < last["student_p50_ms"] <= 0.25
        assert last["teacher_rps"] == 0 and last["teacher_p50_ms"] is None  # nothing new
        assert last["memory_records"] == {"intersection": 7.0, "merge": 2.0}
        assert last["memory_up"] == 1 and last["trainer_up"] == 0
        assert last["teacher_up"] == 1 and last["student_up"] == 0
        own = client.get("/healthz").json()
        assert own["services"] == {
            "memory": "up",
            "teacher": "degraded",
            "student": "not_ready",
            "trainer": "down",
        }
        assert client.get("/readyz").status_code == 200  # the dashboard: ready when serving
        text = client.get("/metrics").text
        for service, outcome in (
            ("trainer", "down"),
            ("student", "not_ready"),
            ("teacher", "degraded"),
            ("memory", "up"),
        ):
            assert (
                f'telldrive_dashboard_scrapes_total{{outcome="{outcome}",service="{service}"}}'
                in text
            )


@pytest.mark.parametrize(
    ("healthz", "readyz", "expect"),
    [
        ((200, {}), (200, _health("ok")), "up"),
        ((200, {}), (200, _health("ok", ("memory",))), "degraded"),
        ((200, {}), (503, _health("no model yet", ready=False)), "not_ready"),
        ((200, {}), (404, {}), "up"),  # a service without /readyz: by its /healthz
        ((503, {}), (404, {}), "not_ready"),
        ((200, {}), (200, {"degraded": ["memory"]}), "up"),  # not a health body: by its status
    ],
)
def test_states_come_from_the_probes(
    healthz: tuple[int, dict[str, Any]], readyz: tuple[int, dict[str, Any]], expect: str
) -> None:
    health = httpx.Response(healthz[0], json=healthz[1])
    ready = httpx.Response(readyz[0], json=readyz[1])
    assert classify(health, ready)[0] == expect


def test_a_readyz_that_times_out_is_not_ready_and_no_answer_is_down() -> None:
    def handler(request: httpx.Request) -> httpx.Response:
        if request.url.host == "memory" and request.url.path == "/readyz":
            raise httpx.ReadTimeout("slow", request=request)
        if request.url.host == "memory":
            return httpx.Response(200, json={})
        raise httpx.ConnectError("refused", request=request)

    settings = _settings(teacher_url="", student_url="")
    with TestClient(create_app(settings, transport=httpx.MockTransport(handler))) as client:
        health = {s["name"]: s for s in _wait(client, 1)["services"]}
    assert health["memory"]["status"] == "not_ready"
    assert "/readyz: ReadTimeout" in health["memory"]["error"]
    assert health["trainer"]["status"] == "down"


def test_empty_url_leaves_a_service_out() -> None:
    handler, _ = _stack()
    app = create_app(
        _settings(trainer_url="", teacher_url=""), transport=httpx.MockTransport(handler)
    )
    with TestClient(app) as client:
        body = _wait(client, 1)
        assert [s["name"] for s in body["services"]] == ["memory", "student"]
        assert "teacher" not in body
        assert client.get("/api/training").json() == {"runs": [], "sources": {}}


def _log(path: Path, lines: list[Any]) -> None:
    path.mkdir(parents=True, exist_ok=True)
    with (path / "log.jsonl").open("w") as f:
        for line in lines:
            f.write((line if isinstance(line, str) else json.dumps(line)) + "\n")


def test_local_runs_are_read_and_odd_lines_skipped(tmp_path: Path) -> None:
    _log(
        tmp_path / "intersection" / "la-ppo" / "seed0",
        [
            {"type": "train", "step": 100, "ep_return": 1.5, "ep_success": 0.2,
             "kl_to_teacher": 0.3, "teacher_coverage": 0.9, "lagrange_multiplier": 1.0},
            '{"type": "train", "step": 200, "ep_return": NaN}',  # non-finite: skipped
            "not json",
            {"type": "train", "step": 300, "ep_return": 2.5, "ep_success": True},
            {"type": "eval", "step": 300, "success_rate": 0.6, "mean_return": 3.0},
            {"type": "other", "step": 1, "ep_return": 9},
            [1, 2],
        ],
    )  # fmt: skip
    _log(tmp_path / "empty", [{"type": "train", "step": "x"}])
    handler, _ = _stack()
    settings = _settings(runs_dir=str(tmp_path))
    with TestClient(create_app(settings, transport=httpx.MockTransport(handler))) as client:
        body = client.get("/api/training").json()
    assert body["sources"] == {"trainer": "unavailable: ConnectError", "local": "ok"}
    (run,) = body["runs"]
    assert run["id"] == "intersection/la-ppo/seed0" and run["source"] == "local"
    assert run["train"]["ep_return"] == [[100, 1.5], [300, 2.5]]
    assert run["train"]["ep_success"] == [[100, 0.2]]  # a bool is no number
    assert run["train"]["kl_to_teacher"] == [[100, 0.3]]
    assert run["eval"] == {"success_rate": [[300, 0.6]], "mean_return": [[300, 3.0]]}


def test_local_runs_cache_until_the_file_changes(tmp_path: Path) -> None:
    _log(tmp_path, [{"type": "train", "step": 1, "ep_return": 1.0}])
    runs = LocalRuns(tmp_path, max_runs=5, max_points=10)
    assert runs.runs()[0]["train"]["ep_return"] == [[1, 1.0]]
    assert runs.runs()[0]["id"] == tmp_path.name
    with (tmp_path / "log.jsonl").open("a") as f:
        f.write(json.dumps({"type": "train", "step": 2, "ep_return": 2.0}) + "\n")
    assert runs.runs()[0]["train"]["ep_return"] == [[1, 1.0], [2, 2.0]]
    assert LocalRuns(tmp_path / "missing", 5, 10).runs() == []


def test_curves_are_thinned_keeping_the_last_point() -> None:
    recs = [{"type": "train", "step": i, "ep_return": float(i)} for i in range(1000)]
    pts = curves(recs, max_points=100)["train"]["ep_return"]
    assert len(pts) <= 101 and pts[0] == [0, 0.0] and pts[-1] == [999, 999.0]


@pytest.mark.parametrize(
    "listing",
    [
        {"runs": [{"id": "r1"}]},
        ["r1"],
        [{"id": "r1", "status": "running"}],  # a RunView lacks request, out, ...
    ],
)
def test_a_trainer_listing_that_is_not_run_views_is_reported_with_its_reason(
    tmp_path: Path, listing: Any
) -> None:
    _log(tmp_path / "mine", [{"type": "train", "step": 1, "ep_return": 2.0}])

    def trainer(request: httpx.Request) -> httpx.Response:
        return httpx.Response(200, json=listing)

    handler, _ = _stack(trainer)
    settings = _settings(runs_dir=str(tmp_path))
    with TestClient(create_app(settings, transport=httpx.MockTransport(handler))) as client:
        body = client.get("/api/training").json()
    assert body["sources"]["trainer"].startswith("unavailable: GET /runs is not a list of runs")
    assert body["sources"]["local"] == "ok"
    assert [r["id"] for r in body["runs"]] == ["mine"]  # the local runs are still shown


def test_trainer_answering_garbage_shows_nothing() -> None:
    handler, _ = _stack(lambda request: httpx.Response(200, content=b"<html>"))
    with TestClient(create_app(_settings(), transport=httpx.MockTransport(handler))) as client:
        body = client.get("/api/training").json()
    assert body["runs"] == [] and body["sources"]["trainer"].startswith("unavailable")


def test_page_and_chart_library_are_served_locally() -> None:
    handler, _ = _stack()
    with TestClient(create_app(_settings(), transport=httpx.MockTransport(handler))) as client:
        page = client.get("/")
        assert page.status_code == 200 and "text/html" in page.headers["content-type"]
        assert '<script src="/static/chart.umd.min.js">' in page.text
        assert "http" not in page.text.replace("http-equiv", "")  # nothing from a CDN
        lib = client.get("/static/chart.umd.min.js")
        assert lib.status_code == 200 and "Chart.js v4" in lib.text[:200]
        assert client.get("/static/dashboard.js").status_code == 200


def test_settings_come_from_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("TELLDRIVE_DASHBOARD_STUDENT_URL", "http://s:9/")
    monkeypatch.setenv("TELLDRIVE_DASHBOARD_RUNS_DIR", "/tmp/runs")
    s = Settings()
    assert s.port == 8005 and s.runs_dir == "/tmp/runs"
    assert s.service_urls()["student"] == "http://s:9"
    assert s.service_urls()["memory"] == "http://127.0.0.1:8001"


def _trainer_view(docs: list[dict[str, Any]]) -> Handler:
    """The trainer service: GET /runs lists RunViews; a run has no videos."""

    def trainer(request: httpx.Request) -> httpx.Response:
        if request.url.path == "/runs":
            return httpx.Response(200, json=docs)
        return httpx.Response(404)

    return trainer


def test_trainer_run_views_read_their_out_folder(tmp_path: Path) -> None:
    _log(tmp_path / "r1", [{"type": "train", "step": s, "kl_to_teacher": 1 / s} for s in (1, 2)])
    docs = [_run_view("r1", str(tmp_path / "r1"))]
    handler, _ = _stack(_trainer_view(docs))
    with TestClient(create_app(_settings(), transport=httpx.MockTransport(handler))) as client:
        (run,) = client.get("/api/training").json()["runs"]
    assert run["id"] == "r1" and run["train"]["kl_to_teacher"] == [[1, 1.0], [2, 0.5]]


def test_trainer_progress_is_collected_poll_after_poll() -> None:
    doc = _run_view("r2", "/nonexistent/r2", {"steps": 10})
    handler, _ = _stack(_trainer_view([doc]))
    with TestClient(create_app(_settings(), transport=httpx.MockTransport(handler))) as client:
        assert client.get("/api/training").json()["runs"] == []
        for step in (100, 200, 200):
            doc["progress"]["latest_train"] = {"type": "train", "step": step, "ep_return": step}
            doc["progress"]["latest_eval"] = {"type": "eval", "step": step, "success_rate": 0.5}
            (run,) = client.get("/api/training").json()["runs"]
    assert run["train"]["ep_return"] == [[100, 100.0], [200, 200.0]]
    assert run["eval"]["success_rate"] == [[100, 0.5], [200, 0.5]]


def test_a_run_in_both_sources_is_listed_once(tmp_path: Path) -> None:
    """telldrive up points the dashboard's runs dir at the trainer's: the run was listed twice
    (and two datasets with one label broke the page's charts)."""
    _log(tmp_path / "r1", [{"type": "train", "step": 1, "ep_return": 1.0}])
    _log(tmp_path / "mine", [{"type": "train", "step": 1, "ep_return": 2.0}])
    docs = [_run_view("r1", str(tmp_path / "r1"))]
    handler, _ = _stack(_trainer_view(docs))
    settings = _settings(runs_dir=str(tmp_path))
    with TestClient(create_app(settings, transport=httpx.MockTransport(handler))) as client:
        body = client.get("/api/training").json()
    assert [(r["id"], r["source"]) for r in body["runs"]] == [("r1", "trainer"), ("mine", "local")]
    assert all("_dir" not in r for r in body["runs"])
    assert body["sources"] == {"trainer": "ok", "local": "ok"}


def test_the_teacher_advice_of_every_process_is_preferred() -> None:
    """With the teacher's shared counts exported (queue workers in other processes), the
    dashboard reads those, not the service process' own counters."""
    from services.teacher.shared import tally
    from telldrive.schemas import Advice

    handler, parts = _stack()
    tea: TeacherMetrics = parts["teacher"]

    def advice(source: str, ms: float, detail: str | None = None) -> Advice:
        return Advice(
            action="cruise",
            probabilities={"cruise": 1.0},
            reasoning="r",
            source=source,  # type: ignore[arg-type]
            latency_ms=ms,
            detail=detail,
        )

    given = [advice("rule", 3.0) for _ in range(40)]
    given.append(advice("fallback", 900.0, "timeout: no answer in 1 s"))
    fields, total = tally(given)
    tea.shared.update({**{k: str(v) for k, v in fields.items()}, "latency_sum": str(total)})
    text = generate_latest(tea.registry).decode()
    assert 'telldrive_teacher_all_advice_total{source="rule"} 40.0' in text
    assert 'telldrive_teacher_all_fallbacks_total{cause="timeout"} 1.0' in text
    assert 'telldrive_teacher_all_advise_seconds_bucket{le="0.005"} 40.0' in text
    assert 'telldrive_teacher_all_advise_seconds_bucket{le="+Inf"} 41.0' in text
    with TestClient(create_app(_settings(), transport=httpx.MockTransport(handler))) as client:
        teacher = _wait(client)["teacher"]
    assert teacher["advice"] == {"rule": 40.0, "fallback": 1.0}
    assert teacher["fallbacks"] == {"timeout": 1.0}
    assert teacher["scope"] == "all processes" and teacher["latency"]["count"] == 41
