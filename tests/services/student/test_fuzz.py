"""Bodies drawn from the service's own OpenAPI schema (and mutations of it): never a 5xx."""

from __future__ import annotations

import json
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from .conftest import AUTH, TOKEN

JSON_LEAF = st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=8)
ANY_JSON = st.recursive(
    JSON_LEAF,
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner),
    max_leaves=12,
)


def from_schema(schema: dict[str, Any], components: dict[str, Any], depth: int = 0) -> Any:
    """A strategy for (mostly) schema-shaped values; sometimes anything, to probe validation."""
    if depth > 6:
        return JSON_LEAF
    if "$ref" in schema:
        return from_schema(components[schema["$ref"].rsplit("/", 1)[1]], components, depth)
    for key in ("anyOf", "oneOf", "allOf"):
        if key in schema:
            return st.one_of([from_schema(s, components, depth + 1) for s in schema[key]])
    if "const" in schema:
        return st.just(schema["const"])
    if "enum" in schema:
        return st.sampled_from(schema["enum"]) | st.text(max_size=12)
    kind = schema.get("type")
    if kind == "object":
        props = schema.get("properties", {})
        required = set(schema.get("required", []))
        fields = {
            k: from_schema(v, components, depth + 1) for k, v in props.items() if k in required
        }
        optional = {
            k: from_schema(v, components, depth + 1) for k, v in props.items() if k not in required
        }
        return st.fixed_dictionaries(fields, optional=optional)
    if kind == "array":
        items = from_schema(schema.get("items", {}), components, depth + 1)
        lo = schema.get("minItems", 0)
        return st.lists(items, min_size=lo, max_size=min(schema.get("maxItems", lo + 12), lo + 12))
    if kind == "number":
        return st.floats() | st.integers()
    if kind == "integer":
        return st.integers()
    if kind == "string":
        return st.text(max_size=20)
    if kind == "boolean":
        return st.booleans()
    if kind == "null":
        return st.none()
    return ANY_JSON


def observation_like() -> Any:
    """18 x 7 observations, the one shape that reaches the model; floats include NaN and inf."""
    row = st.lists(st.floats(width=64), min_size=7, max_size=7)
    return st.lists(row, min_size=17, max_size=19)


def _check(client: Any, path: str, body: Any) -> None:
    raw = json.dumps(body).encode()  # NaN and Infinity as JSON extensions, on purpose
    r = client.post(path, content=raw, headers={"content-type": "application/json", **AUTH})
    assert r.status_code < 500, (path, raw[:300], r.text[:300])
    if r.status_code >= 400:
        assert r.json()["message"]


@pytest.mark.slow
def test_schema_driven_bodies_never_get_a_5xx(make_client: Any, publish: Any) -> None:
    for scenario in ("intersection", "merge", "highway"):
        publish(scenario)  # so that a 503 (no model yet) would be a bug too
    client = make_client(api_token=TOKEN)
    spec = client.get("/openapi.json").json()
    components = spec["components"]["schemas"]
    posts = {
        path: op["post"]["requestBody"]["content"]["application/json"]["schema"]
        for path, op in spec["paths"].items()
        if "post" in op and "requestBody" in op["post"]
    }
    assert {"/decide", "/decide/batch", "/models/reload", "/models/rollback"} <= set(posts)
    bodies = st.one_of(
        *[st.tuples(st.just(p), from_schema(s, components)) for p, s in posts.items()],
        st.tuples(st.sampled_from(sorted(posts)), ANY_JSON),
        st.tuples(
            st.just("/decide"),
            st.fixed_dictionaries(
                {"scenario": st.sampled_from(["intersection", "merge", "highway"])},
                optional={"observation": observation_like(), "deterministic": ANY_JSON},
            ),
        ),
    )

    @settings(
        max_examples=300,
        deadline=None,
        database=None,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
    )
    @given(bodies)
    def run(case: tuple[str, Any]) -> None:
        _check(client, *case)

    run()


def test_raw_garbage_never_gets_a_5xx(make_client: Any, publish: Any) -> None:
    publish("intersection")
    client = make_client()
    for raw in (b"", b"{", b"[1,2", b"\xff\xfe\x00", b"null", b"1e999", b'"x"', b"[]" * 100):
        for path in ("/decide", "/decide/batch"):
            r = client.post(path, content=raw, headers={"content-type": "application/json"})
            assert r.status_code == 422, (path, raw, r.text)
