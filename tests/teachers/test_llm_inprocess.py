"""The LLM teacher in-process (`eval --policy llm`, `scene --teacher llm`, `train --teacher
llm`) against an OpenAI-compatible app served over real HTTP (uvicorn), with a recorded reply."""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

from telldrive.cli import app
from telldrive.schemas import Scene
from telldrive.teachers.llm import LLMTeacher, llm_config
from tests.services.teacher.helpers import FakeLLM, Planned, serve

runner = CliRunner()
FIXTURES = Path(__file__).parent / "fixtures"
CORPUS = json.loads((FIXTURES / "llm_replies.json").read_text())
REPLY = next(c for c in CORPUS["replies"] if c["name"] == "clean_json_after_cot")["reply"]
SECRET = "sk-test-not-for-logs-0123456789"


@pytest.fixture
def llm(monkeypatch: pytest.MonkeyPatch):
    monkeypatch.setenv("TELLDRIVE_LLM_API_KEY", SECRET)
    fake = FakeLLM(default=Planned(content=REPLY))
    with serve(fake.app()) as server:
        yield fake, f"{server.url}/v1"


def test_eval_and_scene_use_the_endpoint(llm: tuple[FakeLLM, str]) -> None:
    fake, url = llm
    args = ["eval", "--policy", "llm", "--llm-base-url", url, "--llm-model", "tiny-1b"]
    result = runner.invoke(
        app, [*args, "--scenario", "intersection", "--episodes", "1", "--no-progress"]
    )
    assert result.exit_code == 0, result.output
    # the reply picks slow_down: decoded where it is available, a repair then a fallback where not
    line = next(ln for ln in result.output.splitlines() if ln.startswith("LLM teacher at"))
    assert line.startswith(f"LLM teacher at {url}: advice ") and "llm " in line, line
    assert "stages json" in line, line
    assert fake.requests and all(r["model"] == "tiny-1b" for r in fake.requests)
    scene = runner.invoke(app, ["scene", "--teacher", "llm", "--llm-base-url", url])
    assert scene.exit_code == 0, scene.output
    assert "LLM teacher (llm):" in scene.output and "Step 1: Collision severity" in scene.output


def test_unreachable_endpoint_is_an_error_before_any_episode() -> None:
    url = "http://127.0.0.1:9/v1"  # nothing listens on the discard port
    for args in (
        ["eval", "--policy", "llm", "--llm-base-url", url],
        ["scene", "--teacher", "llm", "--llm-base-url", url],
    ):
        result = runner.invoke(app, args)
        assert result.exit_code == 2, result.output
        assert f"LLM endpoint {url} does not answer: connection" in result.output
        assert "Traceback" not in result.output


def test_bad_llm_settings_in_the_environment_are_errors_naming_the_variable(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    url = "http://127.0.0.1:9/v1"
    for name, value, said in (
        ("TELLDRIVE_LLM_PROMPT", "v9", "TELLDRIVE_LLM_PROMPT: prompt version 'v9'"),
        ("TELLDRIVE_LLM_MAX_TOKENS", "many", "TELLDRIVE_LLM_MAX_TOKENS: expected an integer"),
        ("TELLDRIVE_LLM_CONCURRENCY", "0", "TELLDRIVE_LLM_CONCURRENCY: expected an integer >= 1"),
        ("TELLDRIVE_LLM_TIMEOUT_S", "nan", "TELLDRIVE_LLM_TIMEOUT_S: expected a number"),
    ):
        with monkeypatch.context() as m:
            m.setenv(name, value)
            for args in (
                ["eval", "--policy", "llm", "--llm-base-url", url],
                ["train", "--scenario", "merge", "--teacher", "llm", "--llm-base-url", url],
            ):
                result = runner.invoke(app, args)
                assert result.exit_code == 2, result.output
                assert said in result.output and "Traceback" not in result.output
    result = runner.invoke(app, ["train", "--scenario", "merge", "--set", "llm_prompt=v9"])
    assert result.exit_code == 2 and "llm_prompt: unknown prompt version 'v9'" in result.output


def test_the_small_prompt_is_sent_when_chosen(
    llm: tuple[FakeLLM, str], monkeypatch: pytest.MonkeyPatch
) -> None:
    fake, url = llm
    fake.default = Planned(content="Decision: slow_down")
    monkeypatch.setenv("TELLDRIVE_LLM_PROMPT", "small")
    monkeypatch.setenv("TELLDRIVE_LLM_MAX_TOKENS", "24")
    monkeypatch.setenv("TELLDRIVE_LLM_CONCURRENCY", "1")
    scene = Scene.model_validate_json((FIXTURES / "scene_intersection.json").read_text())
    config = llm_config(url, "m")
    assert (config.max_concurrency, config.max_tokens) == (1, 24)
    teacher = LLMTeacher(config)
    try:
        advice = teacher.advise_one(scene)
    finally:
        teacher.close()
    assert (advice.source, advice.action) == ("llm", "slow_down")
    sent = fake.requests[-1]
    assert sent["max_tokens"] == 24
    assert sent["messages"][-1]["content"].endswith("Answer with one line: Decision: <action>")


def test_answers_after_the_deadline_are_none(llm: tuple[FakeLLM, str]) -> None:
    fake, url = llm
    fake.default = Planned(content=REPLY, delay_s=3.0)
    scene = Scene.model_validate_json((FIXTURES / "scene_intersection.json").read_text())
    teacher = LLMTeacher(llm_config(url, "m", timeout_s=10.0), deadline_s=0.3)
    try:
        t0 = time.monotonic()
        assert list(teacher.advise([scene, scene])) == [None, None]
        assert time.monotonic() - t0 < 2.0
    finally:
        teacher.close()


@pytest.mark.slow
def test_train_with_the_llm_teacher_never_stores_the_key(
    llm: tuple[FakeLLM, str], tmp_path: Path
) -> None:
    fake, url = llm
    out = tmp_path / "run"
    args = ["train", "--scenario", "merge", "--algo", "la-ppo", "--teacher", "llm"]
    args += ["--llm-base-url", url, "--llm-model", "tiny-1b", "--steps", "40"]
    args += ["--rollout-steps", "20", "--batch-size", "10", "--epochs", "1", "--eval-every", "20"]
    args += ["--eval-episodes", "1", "--num-envs", "1", "--no-progress", "--out", str(out)]
    args += ["--set", "teacher_fraction=0.5"]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    assert "LLM teacher: advice " in result.output and "stages json" in result.output
    cfg = json.loads((out / "config.json").read_text())
    assert (cfg["teacher"], cfg["llm_base_url"], cfg["llm_model"]) == ("llm", url, "tiny-1b")
    first = json.loads((out / "log.jsonl").read_text().splitlines()[0])
    assert first["type"] == "train" and first["teacher_coverage"] == 1.0
    assert len(fake.requests) >= 20  # the guided rollout's states went to the endpoint
    for f in out.rglob("*"):
        if f.is_file():
            assert SECRET.encode() not in f.read_bytes(), f
