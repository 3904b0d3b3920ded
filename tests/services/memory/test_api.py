"""The HTTP API as a user meets it: persisted records, search, auth, errors with messages."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from telldrive.schemas import Scene

from .conftest import DIM, TOKEN, random_z, record


def test_a_record_persists_across_a_restart(make_client: Any, rng: Any) -> None:
    z = random_z(rng)
    first = make_client()
    created = first.post("/memories", json=record(z, reasoning="yield", omega=0.5))
    assert created.status_code == 201
    rid = created.json()["results"][0]["id"]
    first.__exit__(None, None, None)
    again = make_client()
    body = again.get(f"/memories/{rid}").json()
    assert body["reasoning"] == "yield" and body["omega"] == 0.5
    assert body["z"] == pytest.approx(z.tolist(), rel=1e-6)
    hits = again.post("/memories/search", json={"scenario": "intersection", "z": z.tolist()})
    assert hits.json()["hits"][0]["memory"]["id"] == rid


def test_an_empty_store_answers_with_an_empty_list(client: Any) -> None:
    response = client.post("/memories/search", json={"scenario": "merge", "z": [1.0] * DIM})
    assert response.status_code == 200 and response.json()["hits"] == []


def test_search_returns_the_k_most_similar_with_their_similarity(client: Any, rng: Any) -> None:
    z = random_z(rng, 10)
    ids = [r["id"] for r in client.post("/memories", json=[record(v) for v in z]).json()["results"]]
    q = z[4] + 0.01 * random_z(rng)
    body = client.post(
        "/memories/search", json={"scenario": "intersection", "z": q.tolist(), "k": 4}
    ).json()
    sims = [h["similarity"] for h in body["hits"]]
    assert len(sims) == 4 and sims == sorted(sims, reverse=True)
    assert body["hits"][0]["memory"]["id"] == ids[4] and sims[0] > 0.99
    only_close = client.post(
        "/memories/search",
        json={"scenario": "intersection", "z": q.tolist(), "k": 4, "min_similarity": 0.9},
    ).json()
    assert [h["memory"]["id"] for h in only_close["hits"]] == [ids[4]]
    assert client.get(f"/memories/{ids[4]}").json()["hit_count"] == 2


def test_search_by_scene(client: Any, scene: Scene) -> None:
    stored = client.post(
        "/memories",
        json={
            "scenario": scene.scenario,
            "scene": scene.model_dump(mode="json"),
            "action": "slow_down",
        },
    )
    assert stored.status_code == 201, stored.text
    record_ = client.get(f"/memories/{stored.json()['results'][0]['id']}").json()
    assert len(record_["z"]) == DIM and record_["scene_text"]
    body = client.post("/memories/search", json={"scene": scene.model_dump(mode="json")}).json()
    assert body["scenario"] == scene.scenario
    assert body["hits"][0]["similarity"] == pytest.approx(1.0, abs=1e-6)


def test_near_duplicates_update_and_capacity_evicts_over_http(make_client: Any) -> None:
    client = make_client(capacity=2)
    eye = np.eye(DIM)
    first = client.post("/memories", json=record(eye[0])).json()["results"][0]
    dup = client.post("/memories", json=record(eye[0] * 2, reasoning="again")).json()
    assert dup["results"][0] == {"id": first["id"], "status": "updated", "similarity": 1.0}
    client.post("/memories", json=[record(eye[1]), record(eye[2])])
    page = client.get("/memories", params={"scenario": "intersection"}).json()
    assert page["total"] == 2


def test_list_is_filtered_and_paginated(client: Any, rng: Any) -> None:
    client.post("/memories", json=[record(v) for v in random_z(rng, 5)])
    client.post("/memories", json=record(random_z(rng), scenario="highway"))
    page = client.get("/memories", params={"scenario": "intersection", "limit": 2, "offset": 2})
    body = page.json()
    assert body["total"] == 5 and [m["id"] for m in body["items"]] == [3, 4]
    assert client.get("/memories", params={"scenario": "highway"}).json()["total"] == 1


def test_delete_then_get_is_404(client: Any, rng: Any) -> None:
    z = random_z(rng)
    rid = client.post("/memories", json=record(z)).json()["results"][0]["id"]
    assert client.delete(f"/memories/{rid}").status_code == 204
    assert client.get(f"/memories/{rid}").status_code == 404
    assert client.delete(f"/memories/{rid}").status_code == 404
    search = client.post("/memories/search", json={"scenario": "intersection", "z": z.tolist()})
    assert search.json()["hits"] == []


def test_lessons_are_scoped_by_scenario_and_can_be_deactivated(client: Any) -> None:
    made = client.post(
        "/lessons",
        json={
            "scenario": "merge",
            "kind": "constraint",
            "text": "Yield to the lane.",
            "episode": 3,
        },
    )
    assert made.status_code == 201
    client.post("/lessons", json={"scenario": "highway", "kind": "prompt", "text": "Keep right."})
    lid = made.json()["id"]
    patched = client.patch(f"/lessons/{lid}", json={"active": False, "text": "Yield, always."})
    assert patched.json()["active"] is False and patched.json()["text"] == "Yield, always."
    merge = client.get("/lessons", params={"scenario": "merge"}).json()
    assert [(x["episode"], x["kind"]) for x in merge] == [(3, "constraint")]
    assert client.get("/lessons", params={"scenario": "merge", "active": True}).json() == []
    assert client.patch("/lessons/999", json={"active": True}).status_code == 404


@pytest.mark.parametrize(
    ("method", "path", "body"),
    [
        ("post", "/memories", record([1.0] * DIM)),
        ("delete", "/memories/1", None),
        ("post", "/lessons", {"scenario": "merge", "kind": "policy", "text": "x"}),
        ("patch", "/lessons/1", {"active": False}),
    ],
)
def test_mutating_endpoints_need_the_token(
    make_client: Any, method: str, path: str, body: Any
) -> None:
    client = make_client(api_token=TOKEN)
    kwargs = {"json": body} if body is not None else {}
    assert getattr(client, method)(path, **kwargs).status_code == 401
    wrong = {"Authorization": "Bearer nope"}
    assert getattr(client, method)(path, headers=wrong, **kwargs).status_code == 401
    good = {"Authorization": f"Bearer {TOKEN}"}
    assert getattr(client, method)(path, headers=good, **kwargs).status_code in (201, 204, 404, 200)


def test_reads_do_not_need_the_token(make_client: Any) -> None:
    client = make_client(api_token=TOKEN)
    assert client.post("/memories/search", json={"scenario": "merge", "z": [1.0] * DIM}).is_success
    assert client.get("/memories").is_success and client.get("/healthz").is_success


@pytest.mark.parametrize(
    ("body", "message"),
    [
        (record([1.0] * 5), "z has length 5; scenario 'intersection' expects 29"),
        (record([0.0] * DIM), "zero norm"),
        ({**record([1.0] * DIM), "scenario": "roundabout"}, "body.scenario: Input should be"),
        ({**record([1.0] * DIM), "action": "fly"}, "body.action: Input should be"),
        ([], "the batch is empty"),
        ([record([1.0] * DIM)] * 1001, "at most 1000"),
        ({"scenario": "merge", "action": "cruise", "scene_text": "x"}, "give z"),
    ],
)
def test_bad_records_get_422_with_a_message(client: Any, body: Any, message: str) -> None:
    response = client.post("/memories", json=body)
    assert response.status_code == 422
    assert message in response.json()["message"]


@pytest.mark.parametrize("token", ["NaN", "Infinity", "-Infinity", "1e999"])
def test_non_finite_numbers_get_422_not_500(client: Any, token: str) -> None:
    z = ", ".join(["1.0"] * (DIM - 1) + [token])
    for path, body in (
        (
            "/memories",
            f'{{"scenario": "merge", "z": [{z}], "scene_text": "t", "action": "cruise"}}',
        ),
        ("/memories/search", f'{{"scenario": "merge", "z": [{z}]}}'),
    ):
        response = client.post(path, content=body, headers={"content-type": "application/json"})
        assert response.status_code == 422, response.text
        assert "finite" in response.json()["message"]


@pytest.mark.parametrize(
    ("body", "message"),
    [
        ({"scenario": "merge", "z": [1.0] * DIM, "k": 0}, "body.k: Input should be greater"),
        ({"scenario": "merge", "z": [1.0] * DIM, "k": 101}, "body.k: Input should be less"),
        ({"scenario": "merge", "z": [1.0] * 3}, "expects 29"),
        ({"z": [1.0] * DIM}, "scenario is required"),
        ({"scenario": "merge"}, "exactly one of z and scene"),
        ({"scenario": "mars", "z": [1.0] * DIM}, "body.scenario"),
    ],
)
def test_bad_searches_get_422_with_a_message(client: Any, body: Any, message: str) -> None:
    response = client.post("/memories/search", json=body)
    assert response.status_code == 422
    assert message in response.json()["message"]


def test_an_oversized_body_is_refused(make_client: Any) -> None:
    client = make_client(max_body_bytes=4096)
    response = client.post("/memories", json=record([1.0] * DIM, scene_text="x" * 5000))
    assert response.status_code == 413


def test_metrics_count_records_and_searches(client: Any, rng: Any) -> None:
    client.post("/memories", json=[record(v) for v in random_z(rng, 3)])
    client.post("/memories/search", json={"scenario": "intersection", "z": [1.0] * DIM})
    text = client.get("/metrics").text
    assert 'telldrive_memory_records{scenario="intersection"} 3.0' in text
    assert 'telldrive_memory_searches_total{scenario="intersection"} 1.0' in text
    assert "telldrive_memory_search_seconds_bucket" in text


def test_healthz_reports_the_index_consistent_with_the_table(client: Any, rng: Any) -> None:
    client.post("/memories", json=[record(v) for v in random_z(rng, 3)])
    body = client.get("/healthz").json()
    assert body["status"] == "ok" and body["consistent"] is True
    assert body["records"]["intersection"] == body["indexed"]["intersection"] == 3


def test_ready_when_the_index_matches_the_table(client: Any, rng: Any) -> None:
    ids = client.post("/memories", json=[record(v) for v in random_z(rng, 3)]).json()["results"]
    r = client.get("/readyz")
    assert r.status_code == 200, r.text
    body = r.json()
    assert (body["service"], body["status"], body["ready"]) == ("memory", "ok", True)
    assert "matches the table (3 records)" in body["state"]
    client.app.state.store.index["intersection"].remove(ids[0]["id"])  # the index drifts
    r = client.get("/readyz")
    assert r.status_code == 503, r.text
    assert r.json()["status"] == "not_ready" and r.json()["consistent"] is False
    assert "does not match the table" in r.json()["state"]
    live = client.get("/healthz")  # alive all the same
    assert live.status_code == 200 and live.json()["ready"] is False
    responses = client.get("/openapi.json").json()["paths"]["/readyz"]["get"]["responses"]
    assert "503" in responses


def test_openapi_documents_examples(client: Any) -> None:
    schema = client.get("/openapi.json").json()
    components = schema["components"]["schemas"]
    assert components["MemoryCreate"]["examples"][0]["action"] == "slow_down"
    assert "examples" in components["SearchRequest"]
    post = schema["paths"]["/memories"]["post"]["requestBody"]["content"]["application/json"]
    assert set(post["examples"]) == {"one", "batch"}
