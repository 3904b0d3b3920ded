"""The student service through its HTTP API (in-process): decisions, bad input, models."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from services.student.serving import ModelSet
from services.student.settings import Settings
from telldrive import registry
from telldrive.rl import load_checkpoint
from telldrive.schemas import BatchResponse, DecideResponse

from .conftest import AUTH, TOKEN, obs
from .helpers import make_checkpoint


def test_decide_answers_with_the_policy_of_the_current_version(
    make_client: Any, publish: Any, reg: Path
) -> None:
    publish("intersection", seed=1)
    client = make_client()
    r = client.post("/decide", json={"scenario": "intersection", "observation": obs()})
    assert r.status_code == 200, r.text
    body = r.json()
    DecideResponse.model_validate(body)  # the documented response schema
    assert body["model_version"] == 1 and body["scenario"] == "intersection"
    assert body["action_name"] in body["probabilities"]
    assert abs(sum(body["probabilities"].values()) - 1) < 1e-6
    assert 0 < body["server_time_ms"] < 50
    # the same numbers as the checkpoint's own torch forward pass
    policy, _, spec, _, _ = load_checkpoint(registry.version_dir(reg, "intersection", 1))
    with torch.inference_mode():
        out = policy.eval()(torch.tensor([obs()]))
    probs = torch.softmax(out.logits[0], -1).tolist()
    assert body["action"] == int(np.argmax(probs))
    assert body["action_name"] == spec.action_names[body["action"]]
    assert np.allclose([body["probabilities"][n] for n in spec.action_names], probs, atol=1e-5)
    assert abs(body["value"] - float(out.value[0])) < 1e-4


def test_batch_gives_one_decision_per_observation_in_order(make_client: Any, publish: Any) -> None:
    publish("merge")
    client = make_client()
    singles = [
        client.post("/decide", json={"scenario": "merge", "observation": obs(v)}).json()
        for v in (-0.5, 0.0, 0.7)
    ]
    r = client.post(
        "/decide/batch",
        json={"scenario": "merge", "observations": [obs(v) for v in (-0.5, 0.0, 0.7)]},
    )
    assert r.status_code == 200, r.text
    BatchResponse.model_validate(r.json())
    decisions = r.json()["decisions"]
    assert [d["action"] for d in decisions] == [s["action"] for s in singles]
    for d, s in zip(decisions, singles, strict=True):
        assert abs(d["value"] - s["value"]) < 1e-5


def test_decide_from_a_scene_matches_deciding_from_its_observation(
    make_client: Any, publish: Any
) -> None:
    from telldrive.driving import make_env, scene_from_env
    from telldrive.driving.observation import scene_to_observation

    publish("highway")
    client = make_client()
    env = make_env("highway", seed=0)
    env_obs, _ = env.reset()
    scene = scene_from_env(env)
    by_scene = client.post(
        "/decide", json={"scenario": "highway", "scene": scene.model_dump(mode="json")}
    )
    assert by_scene.status_code == 200, by_scene.text
    observation = scene_to_observation(scene)
    assert observation.shape == (18, 7)  # the default layout: Kinematics + ego-state rows
    assert np.allclose(observation[10:], env_obs[10:], atol=1e-5)  # the ego-state rows
    by_obs = client.post(
        "/decide", json={"scenario": "highway", "observation": observation.tolist()}
    )
    assert by_scene.json()["probabilities"] == by_obs.json()["probabilities"]


def test_a_model_trained_without_the_ego_state_takes_the_kinematics_rows(
    make_client: Any, publish: Any, reg: Path, tmp_path: Path
) -> None:
    from telldrive.driving import make_env, scene_from_env
    from telldrive.driving.observation import scene_to_observation

    publish("intersection", shape=(10, 7), env_config={"ego_state": False})
    # written before ego_state was the default: no key, the Kinematics shape
    publish("merge", shape=(10, 7), env_config={})
    client = make_client()
    models = {m["scenario"]: m for m in client.get("/models").json()["models"]}
    assert models["intersection"]["observation_shape"] == [10, 7]
    assert models["intersection"]["ego_state"] is False
    assert models["merge"]["observation_shape"] == [10, 7] and models["merge"]["ego_state"] is False
    env = make_env("intersection", {"ego_state": False}, seed=1)
    env_obs, _ = env.reset()
    assert env_obs.shape == (10, 7)
    scene = scene_from_env(env)
    assert np.allclose(scene_to_observation(scene, ego_state=False), env_obs, atol=1e-5)
    by_scene = client.post(
        "/decide", json={"scenario": "intersection", "scene": scene.model_dump(mode="json")}
    )
    by_obs = client.post(
        "/decide", json={"scenario": "intersection", "observation": env_obs.tolist()}
    )
    assert by_scene.status_code == by_obs.status_code == 200, by_scene.text
    assert by_scene.json()["probabilities"] == pytest.approx(by_obs.json()["probabilities"])
    default_layout = client.post("/decide", json={"scenario": "intersection", "observation": obs()})
    assert default_layout.status_code == 422 and "[10, 7]" in default_layout.json()["message"]
    # a checkpoint that says ego_state false but has the ego-state rows is refused; v1 serves on
    bad = make_checkpoint(tmp_path / "bad", "intersection", env_config={"ego_state": False})
    registry.publish(bad, reg, "intersection")
    r = client.post("/models/reload")
    assert r.status_code == 409 and "(10, 7)" in r.json()["message"], r.text
    assert client.post("/decide", json={"scenario": "intersection", "scene": scene.model_dump(
        mode="json")}).json()["model_version"] == 1  # fmt: skip


def test_sampling_follows_the_policy(make_client: Any, publish: Any) -> None:
    publish("intersection")
    client = make_client()
    body = {"scenario": "intersection", "observation": obs(), "deterministic": False}
    actions = {client.post("/decide", json=body).json()["action"] for _ in range(60)}
    assert len(actions) > 1  # a fresh policy is close to uniform over 5 actions


def test_bad_input_is_a_422_with_a_message_and_counted_by_cause(
    make_client: Any, publish: Any
) -> None:
    publish("intersection")
    client = make_client()
    cases = {
        "shape": {"scenario": "intersection", "observation": obs()[:9]},
        "unknown_scenario": {"scenario": "roundabout", "observation": obs()},
        "validation": {"scenario": "intersection"},
    }
    for cause, body in cases.items():
        r = client.post("/decide", json=body)
        assert r.status_code == 422, (cause, r.text)
        assert r.json()["message"]
    wide = [[1.0] * 8 for _ in range(18)]
    r = client.post("/decide", json={"scenario": "intersection", "observation": wide})
    assert r.status_code == 422 and "[18, 7]" in r.json()["message"]
    for raw in (b'{"scenario": "intersection", "observation": [[NaN]]}', b"{", b""):
        r = client.post("/decide", content=raw, headers={"content-type": "application/json"})
        assert r.status_code == 422, raw
    too_big = [[1e39] * 7 for _ in range(18)]  # finite in JSON, infinite as float32
    r = client.post("/decide", json={"scenario": "intersection", "observation": too_big})
    assert r.status_code == 422 and "infinity" in r.json()["message"]
    r = client.post(
        "/decide/batch",
        json={"scenario": "intersection", "observations": [obs(), obs()[:3]]},
    )
    assert r.status_code == 422 and r.json()["message"].startswith("observations[1]")
    metrics = client.get("/metrics").text
    for cause in ("shape", "unknown_scenario", "validation", "non_finite"):
        assert f'telldrive_student_errors_total{{cause="{cause}"}}' in metrics


def test_body_over_the_limit_is_refused(make_client: Any, publish: Any) -> None:
    publish("intersection")
    client = make_client(max_body_bytes=4096)
    big = b"[" + b"1," * 5000 + b"1]"
    r = client.post("/decide", content=big)
    assert r.status_code == 413 and "over the limit of 4096 bytes" in r.json()["message"]
    chunked = client.post("/decide/batch", content=iter([big[:3000], big[3000:]]))
    assert chunked.status_code == 413  # no Content-Length: counted while reading
    r = client.post("/models/reload", content=b" " * 70_000)
    assert r.status_code == 413
    assert (
        'telldrive_student_errors_total{cause="body_too_large"} 3.0' in client.get("/metrics").text
    )


def test_no_model_yet_is_a_503_that_says_so_and_only_readyz_is_not_ready(
    make_client: Any, publish: Any
) -> None:
    client = make_client()
    r = client.post("/decide", json={"scenario": "merge", "observation": obs()})
    assert r.status_code == 503 and "telldrive publish" in r.json()["message"]
    live = client.get("/healthz")  # liveness: the process serves
    assert live.status_code == 200, live.text
    assert live.json()["status"] == "not_ready" and live.json()["ready"] is False
    assert live.json()["state"].startswith("no model yet")
    ready = client.get("/readyz")
    assert ready.status_code == 503 and ready.json()["state"].startswith("no model yet")
    publish("intersection")
    assert client.post("/models/reload").status_code == 200
    ready = client.get("/readyz")
    assert ready.status_code == 200, ready.text
    body = ready.json()
    assert body["status"] == "ok" and body["models"] == {"intersection": 1}
    assert body["state"] == "serving intersection v1" and body["service"] == "student"


def test_a_missing_registry_is_logged_and_reported(
    make_client: Any, tmp_path: Path, caplog: Any
) -> None:
    missing = (tmp_path / "no" / "such" / "registry").resolve()
    with caplog.at_level(logging.WARNING, logger="telldrive.student"):
        client = make_client(registry=str(missing))
    assert f"model registry {missing} does not exist" in caplog.text
    for path in ("/healthz", "/readyz"):
        body = client.get(path).json()
        assert body["registry"] == str(missing)
        assert f"registry directory {missing} does not exist" in body["state"], body
        assert body["checks"]["registry"]["ok"] is False
    models = client.get("/models").json()
    assert models["registry"] == str(missing) and models["registry_exists"] is False
    missing.mkdir(parents=True)
    models = client.get("/models").json()
    assert models["registry_exists"] is True
    assert client.get("/healthz").json()["checks"]["registry"]["ok"] is True


def test_models_shows_the_registry_in_use(make_client: Any, reg: Path, publish: Any) -> None:
    publish("intersection")
    body = make_client().get("/models").json()
    assert body["registry"] == str(reg.resolve()) and body["registry_exists"] is True


def test_reload_swaps_in_a_published_version_and_rollback_returns(
    make_client: Any, publish: Any
) -> None:
    publish("intersection", seed=1)
    client = make_client(api_token=TOKEN)
    assert client.get("/healthz").json()["models"] == {"intersection": 1}
    publish("intersection", seed=2)
    assert client.post("/models/reload").status_code == 401
    r = client.post("/models/reload", json={"scenario": "intersection"}, headers=AUTH)
    assert r.status_code == 200, r.text
    assert r.json()["results"][0] == {
        "scenario": "intersection",
        "status": "loaded",
        "version": 2,
        "previous": 1,
        "message": "serving v2",
    }
    decide = {"scenario": "intersection", "observation": obs()}
    assert client.post("/decide", json=decide).json()["model_version"] == 2
    r = client.post("/models/rollback", json={"scenario": "intersection"}, headers=AUTH)
    assert r.status_code == 200 and r.json()["version"] == 1, r.text
    assert client.post("/decide", json=decide).json()["model_version"] == 1
    view = client.get("/models").json()["models"][0]
    assert view["version"] == 1 and view["registry_current"] == 1
    assert view["registry_versions"] == [1, 2]
    r = client.post("/models/rollback", json={"scenario": "intersection"}, headers=AUTH)
    assert r.status_code == 409 and "no version before" in r.json()["message"]
    metrics = client.get("/metrics").text
    assert 'telldrive_student_decide_seconds_count{scenario="intersection",version="v2"} 1.0' in (
        metrics
    )


def test_corrupt_or_mismatched_checkpoint_is_refused_and_the_old_one_keeps_serving(
    make_client: Any, publish: Any, reg: Path, tmp_path: Path
) -> None:
    publish("intersection")
    client = make_client()
    decide = {"scenario": "intersection", "observation": obs()}
    # corrupt weights: flipped bytes in the tensor data, caught by the golden output
    publish("intersection", seed=5)
    weights = registry.version_dir(reg, "intersection", 2) / "model.safetensors"
    data = bytearray(weights.read_bytes())
    data[-400:-200] = bytes(200)
    weights.write_bytes(bytes(data))
    # a truncated file, and a network for another observation shape
    publish("intersection", seed=6)
    weights3 = registry.version_dir(reg, "intersection", 3) / "model.safetensors"
    weights3.write_bytes(weights3.read_bytes()[:100])
    wrong = make_checkpoint(tmp_path / "wrong", "intersection", shape=(5, 7))
    for version in (2, 3, 4):
        if version == 4:
            registry.publish(wrong, reg, "intersection")
        else:
            registry.set_current(reg, "intersection", version)
        r = client.post("/models/reload")
        assert r.status_code == 409, r.text
        assert "v1 keeps serving" in r.json()["message"]
        assert client.post("/decide", json=decide).json()["model_version"] == 1
    assert client.get("/models").json()["models"][0]["last_error"]


def test_a_request_in_flight_finishes_on_the_model_it_started_with(publish: Any, reg: Path) -> None:
    publish("intersection", seed=1)
    models = ModelSet(Settings(registry=str(reg)))
    models.sync()
    taken = models.get("intersection")  # what a request holds from its start
    publish("intersection", seed=2)
    assert models.sync(["intersection"])[0].status == "loaded"
    assert models.get("intersection").version == 2
    d = models.decide_one(taken, obs(), True)  # still answers, on v1's own engine
    assert taken.version == 1 and np.isfinite(d.value)


def test_numpy_engine_matches_torch_for_every_algorithm(tmp_path: Path) -> None:
    from services.student.engine import TorchEngine
    from services.student.fast.engine import NumpyEngine

    rng = np.random.default_rng(0)
    x = rng.uniform(-1, 1, size=(8, 18, 7)).astype(np.float32)
    for algo in ("v-ppo", "a-ppo", "la-ppo"):
        ckpt = make_checkpoint(tmp_path / algo, algo=algo, seed=3)
        policy = load_checkpoint(ckpt)[0]
        fast, ref = NumpyEngine(policy, (18, 7)), TorchEngine(policy, (18, 7))
        a, b = fast.batch(x), ref.batch(x)
        assert np.allclose(a.logits, b.logits, atol=1e-5), algo
        assert np.allclose(a.value, b.value, atol=1e-5), algo
        fast.input[0] = x[3]
        assert np.allclose(fast.one().logits[0], b.logits[3], atol=1e-5), algo


def test_openapi_documents_the_decide_body_with_an_example(make_client: Any) -> None:
    spec = make_client().get("/openapi.json").json()
    body = spec["paths"]["/decide"]["post"]["requestBody"]["content"]["application/json"]
    schema = spec["components"]["schemas"][body["schema"]["$ref"].rsplit("/", 1)[1]]
    example = schema["examples"][0]
    assert len(example["observation"]) == 18 and len(example["observation"][0]) == 7


def test_an_unexpected_error_on_the_fast_path_is_a_logged_500(
    make_client: Any, publish: Any, monkeypatch: Any, caplog: Any
) -> None:
    publish("intersection")
    client = make_client()
    assert client.app.fast_parts is not None  # the fast path answers /decide

    def bug(*args: Any) -> bytes:
        raise RuntimeError("a bug")

    monkeypatch.setattr("services.student.fast.asgi.decide_json", bug)
    r = client.post("/decide", json={"scenario": "intersection", "observation": obs()})
    assert r.status_code == 500 and r.text == "Internal Server Error"
    assert "unexpected error on /decide" in caplog.text
    assert client.get("/healthz").status_code == 200  # the rest of the app is untouched


def test_the_documented_example_body_is_answered(make_client: Any, publish: Any) -> None:
    """docs/student.md's curl sends docs/decide-example.json: it must stay a valid body."""
    import json

    body = json.loads((Path(__file__).parents[3] / "docs" / "decide-example.json").read_text())
    publish("intersection", seed=1)
    r = make_client().post("/decide", json=body)
    assert r.status_code == 200, r.text
    assert r.json()["scenario"] == "intersection"
