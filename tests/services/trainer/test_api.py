"""The trainer service with a fake worker (tests/services/trainer/fake_worker.py)."""

from __future__ import annotations

import json
import os
import sys
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from services.trainer.app import create_app
from services.trainer.runs import STATE_FILE
from services.trainer.settings import Settings
from telldrive.testing import wait_for

with warnings.catch_warnings():
    warnings.simplefilter("ignore")
    from fastapi.testclient import TestClient

FAKE = str(Path(__file__).with_name("fake_worker.py"))
TOKEN = "trainer-token"


def settings(tmp_path: Path, **kw: Any) -> Settings:
    base: dict[str, Any] = {
        "runs_dir": str(tmp_path / "runs"),
        "worker_command": [sys.executable, FAKE],
        "poll_s": 0.02,
        "stop_grace_s": 5.0,
    }
    return Settings(**{**base, **kw})


@pytest.fixture
def client(tmp_path: Path) -> Iterator[TestClient]:
    with TestClient(create_app(settings(tmp_path))) as c:
        yield c


def status_of(client: TestClient, run_id: str, wanted: str) -> dict[str, Any]:
    def check() -> dict[str, Any] | None:
        body: dict[str, Any] = client.get(f"/runs/{run_id}").json()
        return body if body["status"] == wanted else None

    result: dict[str, Any] = wait_for(check)
    return result


@pytest.mark.parametrize(
    ("body", "where"),
    [
        ({"scenario": "roundabout"}, "scenario"),
        ({"scenario": "intersection", "steps": 0}, "steps"),
        ({"scenario": "intersection", "algo": "dqn"}, "algo"),
        ({"scenario": "intersection", "teacher": "gpt"}, "teacher"),
        ({"scenario": "intersection", "env_config": {"no_such_key": 1}}, "no_such_key"),
        ({"scenario": "intersection", "bogus": 1}, "bogus"),
        ({"scenario": "intersection", "rollout_steps": 1}, "rollout_steps"),
        # what TrainConfig checks across fields is refused at once, not as a failed run
        (
            {"scenario": "merge", "num_envs": 8, "rollout_steps": 4},
            "rollout_steps must be >= num_envs",
        ),
        ({"scenario": "intersection", "teacher": "remote"}, "no redis_url"),
        ({"scenario": "merge", "llm_model": "m"}, "llm_model: only with teacher 'llm'"),
        ({"scenario": "merge", "teacher": "llm", "llm_base_url": "ftp://x"}, "llm_base_url"),
        # Regression (found by schemathesis): max_steps was documented but never enforced.
        ({"scenario": "intersection", "steps": 10**9}, "steps: at most 10000000"),
        ({"scenario": "intersection", "env_config": {"duration": -3}}, "'duration' must be in"),
        (
            {"scenario": "merge", "algo": "v-ppo", "hindsight_every": 100},
            "hindsight_every: hindsight corrections are la-ppo's",
        ),
        ({"scenario": "merge", "hindsight_nodes": 0}, "hindsight_nodes"),
        ({"scenario": "merge", "hindsight_nodes": 10**6}, "hindsight_nodes"),
        ({"scenario": "merge", "teacher_params": {"nope": 1.0}}, "teacher_params.nope"),
        ({"scenario": "merge", "teacher_params": {"buffer_s": 9.0}}, "teacher_params.buffer_s"),
        (
            {"scenario": "merge", "algo": "a-ppo", "teacher_params": {"buffer_s": 0.0}},
            "teacher_params: the offline experts' parameters guide la-ppo",
        ),
        # the default batched simulation refuses what it does not reproduce, naming the key
        (
            {"scenario": "merge", "env_config": {"show_trajectories": True}},
            "show_trajectories must be false",
        ),
    ],
)
def test_bad_requests_get_422_with_a_message(
    client: TestClient, body: dict[str, Any], where: str
) -> None:
    r = client.post("/runs", json=body)
    assert r.status_code == 422, r.text
    assert where in r.json()["message"]
    assert client.get("/runs").json() == []


def test_a_run_finishes_with_progress_and_the_next_one_queues(client: TestClient) -> None:
    slow = client.post("/runs", json={"scenario": "intersection", "steps": 1000, "seed": 2})
    assert slow.status_code == 201
    first = slow.json()
    assert first["status"] == "running"
    queued = client.post("/runs", json={"scenario": "merge", "steps": 40, "algo": "v-ppo"}).json()
    assert queued["status"] == "queued" and queued["progress"] is None
    stopped = client.post(f"/runs/{first['id']}/stop")
    assert stopped.status_code == 202 and stopped.json()["stop_requested"]
    status_of(client, first["id"], "stopped")
    done = status_of(client, queued["id"], "finished")
    assert done["returncode"] == 0
    p = done["progress"]
    assert p["steps_done"] == 40 and p["fraction"] == 1.0 and p["iterations"] == 4
    assert p["latest_train"]["step"] == 40 and p["latest_eval"]["success_rate"] == 0.5
    argv = json.loads((Path(done["out"]) / "argv.json").read_text())
    config = json.loads((Path(done["out"]) / "config.json").read_text())
    assert config["scenario"] == "merge" and config["algo"] == "v-ppo"  # what the worker trains
    assert f"--config={Path(done['out']) / 'config.json'}" in argv and "--no-progress" in argv
    assert f"--out={done['out']}" in argv
    assert [r["id"] for r in client.get("/runs").json()] == [first["id"], queued["id"]]


def test_stop_and_lookup_errors(client: TestClient) -> None:
    assert client.get("/runs/nope").status_code == 404
    assert client.post("/runs/nope/stop").status_code == 404
    run = client.post("/runs", json={"scenario": "intersection", "steps": 10}).json()
    status_of(client, run["id"], "finished")
    r = client.post(f"/runs/{run['id']}/stop")
    assert r.status_code == 409 and "already finished" in r.json()["message"]


def test_a_failing_worker_is_reported(client: TestClient) -> None:
    run = client.post("/runs", json={"scenario": "intersection", "steps": 10, "seed": 1}).json()
    failed = status_of(client, run["id"], "failed")
    assert failed["returncode"] == 3 and "something broke" in failed["error"]


def test_options_reach_the_worker(tmp_path: Path) -> None:
    s = settings(tmp_path, registry=str(tmp_path / "models"), redis_url="redis://x:1/0")
    with TestClient(create_app(s)) as c:
        body = {
            "scenario": "intersection",
            "steps": 10,
            "env_config": {"duration": 5},
            "rollout_steps": 20,
            "batch_size": 8,
            "epochs": 1,
            "eval_every": 20,
            "eval_episodes": 1,
            "select_every": 20,
            "select_episodes": 2,
            "num_envs": 1,
            "hindsight_every": 20,
            "hindsight_episodes": 2,
            "hindsight_nodes": 30,
            "hindsight_coef": 0.5,
        }
        run = c.post("/runs", json=body).json()
        done = status_of(c, run["id"], "finished")
    out = Path(done["out"])
    argv = json.loads((out / "argv.json").read_text())
    for arg in (f"--registry={tmp_path / 'models'}", "--redis-url=redis://x:1/0"):
        assert arg in argv
    config = json.loads((out / "config.json").read_text())  # a whole TrainConfig
    from telldrive.rl import TrainConfig

    assert TrainConfig.model_validate(config).rollout_steps == 20
    want = {"rollout_steps": 20, "batch_size": 8, "epochs": 1, "eval_every": 20,
            "eval_episodes": 1, "select_every": 20, "select_episodes": 2, "num_envs": 1,
            "env_config": {"duration": 5}, "hindsight_every": 20, "hindsight_episodes": 2,
            "hindsight_nodes": 30, "hindsight_coef": 0.5}  # fmt: skip
    assert {k: config[k] for k in want} == want


def test_remote_teacher_runs_reflect_on_the_teacher_service_with_its_token(
    tmp_path: Path,
) -> None:
    s = settings(
        tmp_path, teacher_url="http://teacher:8002", api_token=TOKEN, redis_url="redis://x:1/0"
    )
    auth = {"Authorization": f"Bearer {TOKEN}"}
    with TestClient(create_app(s)) as c:
        remote = c.post(
            "/runs", json={"scenario": "merge", "steps": 10, "teacher": "remote"}, headers=auth
        ).json()
        status_of(c, remote["id"], "finished")
        rule = c.post("/runs", json={"scenario": "merge", "steps": 10}, headers=auth).json()
        status_of(c, rule["id"], "finished")
    remote_out, rule_out = Path(remote["out"]), Path(rule["out"])
    remote_cfg = json.loads((remote_out / "config.json").read_text())
    assert remote_cfg["reflect_url"] == "http://teacher:8002"
    assert remote_cfg["teacher_redis_url"] == "redis://x:1/0"
    assert json.loads((rule_out / "config.json").read_text())["reflect_url"] is None
    assert (remote_out / "reflect_token").read_text() == TOKEN  # by environment, not argv
    for f in ("argv.json", "config.json"):
        assert TOKEN not in (remote_out / f).read_text()


def test_llm_teacher_runs_get_the_endpoint_and_the_key_by_environment(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from tests.services.teacher.helpers import FakeLLM, serve

    secret = "sk-trainer-test-0123456789"
    monkeypatch.setenv("TELLDRIVE_LLM_API_KEY", secret)
    with serve(FakeLLM().app()) as llm, TestClient(create_app(settings(tmp_path))) as c:
        url = f"{llm.url}/v1"
        body = {"scenario": "merge", "steps": 10, "teacher": "llm"}
        run = c.post("/runs", json={**body, "llm_base_url": url, "llm_model": "tiny"}).json()
        done = status_of(c, run["id"], "finished")
        # an endpoint that does not answer: refused at submission, with the URL, and counted
        dead = "http://127.0.0.1:9/v1"
        r = c.post("/runs", json={**body, "llm_base_url": dead})
        assert r.status_code == 422, r.text
        message = r.json()["message"]
        assert f"teacher llm: LLM endpoint {dead} does not answer: connection" in message
        assert "telldrive_trainer_llm_unreachable_total 1.0" in c.get("/metrics").text
        monkeypatch.setenv("TELLDRIVE_LLM_PROMPT", "v9")  # the service's own setting is bad
        r = c.post("/runs", json={**body, "llm_base_url": url})
        assert r.status_code == 503 and "TELLDRIVE_LLM_PROMPT" in r.json()["message"], r.text
        assert [v["id"] for v in c.get("/runs").json()] == [run["id"]]
    out = Path(done["out"])
    config = json.loads((out / "config.json").read_text())
    assert (config["teacher"], config["llm_base_url"], config["llm_model"]) == ("llm", url, "tiny")
    assert (out / "llm_key").read_text() == secret  # by environment, never argv or the record
    for f in ("argv.json", "config.json"):
        assert secret not in (out / f).read_text()
    assert secret not in (tmp_path / "runs" / STATE_FILE).read_text()


def test_mutating_endpoints_need_the_token(tmp_path: Path) -> None:
    with TestClient(create_app(settings(tmp_path, api_token=TOKEN))) as c:
        body = {"scenario": "intersection", "steps": 10}
        assert c.post("/runs", json=body).status_code == 401
        ok = c.post("/runs", json=body, headers={"Authorization": f"Bearer {TOKEN}"})
        assert ok.status_code == 201
        assert c.post(f"/runs/{ok.json()['id']}/stop").status_code == 401
        assert c.get("/runs").status_code == 200 and c.get("/healthz").status_code == 200


def test_metrics(client: TestClient) -> None:
    run = client.post("/runs", json={"scenario": "intersection", "steps": 20}).json()
    status_of(client, run["id"], "finished")
    text = client.get("/metrics").text
    assert 'telldrive_trainer_runs{status="finished"} 1.0' in text
    labels = f'algo="la-ppo",run="{run["id"]}",scenario="intersection"'
    assert f"telldrive_trainer_eval_success_rate{{{labels}}} 0.5" in text
    assert f"telldrive_trainer_eval_mean_return{{{labels}}} 1.5" in text
    assert f"telldrive_trainer_train_steps{{{labels}}} 20.0" in text
    health = client.get("/healthz").json()
    assert health["status"] == "ok" and health["runs"] == {"finished": 1}


def test_ready_while_the_runs_dir_is_writable_and_the_worker_runs(tmp_path: Path) -> None:
    with TestClient(create_app(settings(tmp_path))) as c:
        r = c.get("/readyz")
        assert r.status_code == 200, r.text
        body = r.json()
        assert (body["service"], body["status"], body["ready"]) == ("trainer", "ok", True)
        assert set(body["checks"]) == {"runs_dir", "worker", "supervisor"}
        runs = tmp_path / "runs"
        runs.rename(tmp_path / "moved")
        runs.write_text("not a directory")  # the runs dir is gone: runs cannot be written
        r = c.get("/readyz")
        assert r.status_code == 503, r.text
        assert "runs dir" in r.json()["state"] and r.json()["checks"]["runs_dir"]["ok"] is False
        live = c.get("/healthz")
        assert live.status_code == 200 and live.json()["status"] == "not_ready"
        responses = c.get("/openapi.json").json()["paths"]["/readyz"]["get"]["responses"]
        assert "503" in responses
        runs.unlink()
        (tmp_path / "moved").rename(runs)  # back, for the state file written at shutdown
        assert c.get("/readyz").status_code == 200
    missing = settings(tmp_path / "other", worker_command=["/no/such/telldrive", "train"])
    with TestClient(create_app(missing)) as c:
        r = c.get("/readyz")
        assert r.status_code == 503 and "/no/such/telldrive" in r.json()["state"]


def test_state_survives_a_restart(tmp_path: Path) -> None:
    with TestClient(create_app(settings(tmp_path))) as c:
        done = c.post("/runs", json={"scenario": "intersection", "steps": 10}).json()
        status_of(c, done["id"], "finished")
        slow = c.post("/runs", json={"scenario": "intersection", "steps": 10**6, "seed": 2})
        queued = c.post("/runs", json={"scenario": "highway", "steps": 10}).json()
        assert slow.json()["status"] == "running" and queued["status"] == "queued"
        # leave the state file as a killed service would: the worker gone, nothing updated
        state = json.loads((tmp_path / "runs" / STATE_FILE).read_text())
    # the shutdown stopped the slow run; pretend the service died instead, mid-run
    for r in state["runs"]:
        if r["id"] == slow.json()["id"]:
            r.update(status="running", stop_requested=False, finished_at=None, error=None)
        if r["id"] == queued["id"]:
            r.update(status="queued")
    (tmp_path / "runs" / STATE_FILE).write_text(json.dumps(state))
    with TestClient(create_app(settings(tmp_path))) as c:
        assert c.get(f"/runs/{done['id']}").json()["status"] == "finished"
        lost = c.get(f"/runs/{slow.json()['id']}").json()
        assert lost["status"] == "failed" and "while the service was down" in lost["error"]
        status_of(c, queued["id"], "finished")  # the queue goes on after the restart


def test_a_worker_left_running_is_adopted(tmp_path: Path) -> None:
    s = settings(tmp_path, stop_runs_on_shutdown=False)
    with TestClient(create_app(s)) as c:
        run = c.post("/runs", json={"scenario": "intersection", "steps": 10**6, "seed": 2}).json()
        assert run["status"] == "running"
    with TestClient(create_app(s)) as c:
        adopted = c.get(f"/runs/{run['id']}").json()
        assert adopted["status"] == "running"
        wait_for(lambda: c.get(f"/runs/{run['id']}").json()["progress"]["steps_done"] > 0)
        assert c.post(f"/runs/{run['id']}/stop").status_code == 202
        status_of(c, run["id"], "stopped")


def test_shutdown_stops_running_workers(tmp_path: Path) -> None:
    with TestClient(create_app(settings(tmp_path))) as c:
        run = c.post("/runs", json={"scenario": "intersection", "steps": 10**6, "seed": 2}).json()
        pid = run["pid"]
        wait_for(lambda: c.get(f"/runs/{run['id']}").json()["progress"]["steps_done"] > 0)
    with TestClient(create_app(settings(tmp_path))) as c:
        after = c.get(f"/runs/{run['id']}").json()
    assert after["status"] == "stopped" and after["returncode"] == 0
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)


def test_videos_are_listed_newest_first_and_served_by_name_only(tmp_path: Path) -> None:
    with TestClient(create_app(settings(tmp_path, videos=2))) as c:
        run = c.post("/runs", json={"scenario": "merge", "steps": 10, "algo": "v-ppo"}).json()
        done = status_of(c, run["id"], "finished")
        argv = json.loads((Path(done["out"]) / "argv.json").read_text())
        assert "--videos=2" in argv  # the worker records its new bests, keeping 2
        assert c.get(f"/runs/{run['id']}/videos").json() == []
        videos = Path(done["out"]) / "videos"
        videos.mkdir()
        for k, name in enumerate(["best-step00000010-merge-seed0.mp4", "best-step00000020-x.gif"]):
            (videos / name).write_bytes(b"\x00\x00\x00\x18ftypmp42" + bytes(k))
            os.utime(videos / name, (1000 + k, 1000 + k))
        (videos / ".hidden.mp4").write_bytes(b"x")
        (Path(done["out"]) / "secret.mp4").write_bytes(b"x")
        listed = c.get(f"/runs/{run['id']}/videos").json()
        assert [v["name"] for v in listed] == [
            "best-step00000020-x.gif",
            "best-step00000010-merge-seed0.mp4",
        ]
        assert [v["step"] for v in listed] == [20, 10]
        assert listed[0]["media_type"] == "image/gif" and listed[1]["size_bytes"] == 12
        clip = c.get(listed[1]["url"])
        assert clip.status_code == 200 and clip.headers["content-type"] == "video/mp4"
        assert clip.content.startswith(b"\x00\x00\x00\x18ftyp")
        for bad in ("..%2Fsecret.mp4", "..%5Csecret.mp4", ".hidden.mp4", "run.json", "nope.mp4"):
            r = c.get(f"/runs/{run['id']}/videos/{bad}")
            assert r.status_code == 404 and b"ftyp" not in r.content, bad
        assert c.get("/runs/nope/videos").status_code == 404
        assert c.get("/runs/nope/videos/a.mp4").status_code == 404


def test_run_requests_are_declared_by_trainconfig(client: TestClient) -> None:
    """Each POST /runs field is TrainConfig's field: same type (or that or null), default
    (or null, meaning TrainConfig's), description and bounds, the API's own limits on top."""
    from telldrive.rl.config import TrainConfig
    from telldrive.schemas import RunRequest

    for name, field in RunRequest.model_fields.items():
        source = TrainConfig.model_fields[name]
        assert field.annotation in (source.annotation, source.annotation | None), name
        if field.default is None and source.default is not None:
            assert field.annotation == source.annotation | None, name
            assert f"null: TrainConfig's default, {source.default!r}" in str(field.description)
        else:
            assert field.get_default(call_default_factory=True) == source.get_default(
                call_default_factory=True
            ), name
        assert all(m in field.metadata for m in source.metadata), name
    # null for an optional field is TrainConfig's default, as before
    r = client.post("/runs", json={"scenario": "merge", "steps": 100, "rollout_steps": None})
    assert r.status_code == 201, r.text
    assert r.json()["request"]["rollout_steps"] is None


def test_a_run_request_carries_the_teachers_starting_parameters(client: TestClient) -> None:
    body = {"scenario": "merge", "steps": 100, "teacher_params": {"buffer_s": 0.0}}
    r = client.post("/runs", json=body)
    assert r.status_code == 201, r.text
    assert r.json()["request"]["teacher_params"] == {"buffer_s": 0.0}


def test_the_teachers_starting_parameters_reach_the_runs_config(tmp_path: Path) -> None:
    from services.trainer.models import train_config
    from telldrive.schemas import RunRequest

    body = {"scenario": "merge", "steps": 100, "teacher_params": {"buffer_s": 0.0}}
    cfg = train_config(RunRequest.model_validate(body), settings(tmp_path))
    assert cfg.teacher_params == {"buffer_s": 0.0}
