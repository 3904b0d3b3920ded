"""Bad bodies, paths and queries of every endpoint: always a 4xx with a message, never a 500."""

from __future__ import annotations

import json
import random
from typing import Any

from .conftest import DIM, TOKEN, record

WEIRD: list[Any] = [
    None, True, 0, -1, 2**70, -(2**70), 1e308, "", "x" * 300, "NaN", [], {}, [None],
    {"a": {"b": [1, {"c": None}]}}, [[1.0] * DIM], "intersection", 3.5,
]  # fmt: skip


def _mutations(rng: random.Random, body: Any, n: int) -> list[Any]:
    out: list[Any] = []
    for _ in range(n):
        mutated = json.loads(json.dumps(body))
        target = mutated[0] if isinstance(mutated, list) and mutated else mutated
        if isinstance(target, dict) and target:
            key = rng.choice(sorted(target))
            choice = rng.random()
            if choice < 0.3:
                del target[key]
            elif choice < 0.8:
                target[key] = rng.choice(WEIRD)
            else:
                target["unexpected_" + key] = 1
        if rng.random() < 0.1:
            mutated = rng.choice(WEIRD)
        out.append(mutated)
    return out


RAW = [b"", b"{", b"[1,2", b"\xff\xfe\x00", b'{"z": [NaN]}', b"null", b"1e999", b'"x"']


def test_fuzzed_bodies_never_get_a_500(make_client: Any) -> None:
    client = make_client(capacity=3, api_token=TOKEN)
    auth = {"Authorization": f"Bearer {TOKEN}"}
    rng = random.Random(0)
    valid = {
        ("post", "/memories"): record([1.0] * DIM, reasoning="r", seed=1, episode=2),
        ("post", "/memories/search"): {"scenario": "merge", "z": [1.0] * DIM, "k": 3},
        ("post", "/lessons"): {"scenario": "merge", "kind": "prompt", "text": "t", "episode": 1},
        ("patch", "/lessons/1"): {"text": "t", "active": False},
    }
    client.post("/lessons", json=valid[("post", "/lessons")], headers=auth)
    statuses: list[int] = []
    for (method, path), body in valid.items():
        for bad in [*_mutations(rng, body, 60), *_mutations(rng, [body, body], 15)]:
            response = client.request(method, path, json=bad, headers=auth)
            assert response.status_code < 500, (path, bad, response.text)
            statuses.append(response.status_code)
            if response.status_code >= 400:
                assert response.json()["message"], (path, bad)
        for raw in RAW:
            response = client.request(
                method, path, content=raw, headers={**auth, "content-type": "application/json"}
            )
            assert 400 <= response.status_code < 500, (path, raw, response.text)
    assert statuses.count(422) > 100  # the mutations did hit validation


def test_fuzzed_paths_and_queries_never_get_a_500(client: Any) -> None:
    for rid in ["0", "-1", "abc", str(2**63), str(2**70), "1.5", "%00"]:
        for method in ("get", "delete"):
            assert 400 <= client.request(method, f"/memories/{rid}").status_code < 500
        assert 400 <= client.patch(f"/lessons/{rid}", json={"active": True}).status_code < 500
    for params in [
        {"limit": 0}, {"limit": 10**6}, {"offset": -1}, {"offset": 2**70}, {"scenario": "mars"},
        {"limit": "x"},
    ]:  # fmt: skip
        assert 400 <= client.get("/memories", params=params).status_code < 500, params
    for params in [{"active": "maybe"}, {"scenario": ""}]:
        assert 400 <= client.get("/lessons", params=params).status_code < 500, params
