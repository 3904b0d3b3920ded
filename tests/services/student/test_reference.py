"""The speed layer (services/student/fast/) answers what the reference path answers.

Reference: ``engine=torch`` (eager PyTorch) and ``fast_path=false`` (FastAPI routes, pydantic
replies, prometheus_client's Counter and Histogram). Speed layer: the defaults (the numpy
engine, the ASGI fast path, reply templates, the decision collector). The same requests, good
and bad, get the same status, the same body (numbers within float32 rounding; the server time
aside) and the same decision counts in /metrics.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from services.student.engine import TorchEngine
from services.student.fast.engine import NumpyEngine

from .conftest import obs


def _close(a: Any, b: Any) -> bool:
    """Equal JSON, floats within float32 rounding of the network's arithmetic."""
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_close(a[k], b[k]) for k in a)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_close(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, float) or isinstance(b, float):
        return math.isclose(a, b, rel_tol=1e-4, abs_tol=1e-5)
    return bool(a == b)


def _observations(n: int) -> list[list[list[float]]]:
    rng = np.random.default_rng(7)
    out = []
    for k in range(n):
        x = rng.uniform(-1, 1, size=(18, 7))
        x[1 + k % 9 : 10] = 0.0  # some vehicles absent
        out.append(x.tolist())
    return out


def _decision_counts(client: Any) -> dict[str, float]:
    counts = {}
    for line in client.get("/metrics").text.splitlines():
        name = line.split("{")[0]
        if name in ("telldrive_student_decisions_total", "telldrive_student_decide_seconds_count"):
            key, value = line.rsplit(" ", 1)
            counts[key] = float(value)
    return counts


@pytest.mark.parametrize("algo", ["v-ppo", "la-ppo"])
def test_the_speed_layer_answers_what_the_reference_answers(
    make_client: Any, publish: Any, algo: str
) -> None:
    publish("intersection", algo=algo, seed=5)
    fast = make_client(max_body_bytes=4096)
    reference = make_client(engine="torch", fast_path=False, max_body_bytes=4096)
    assert fast.app.fast_parts is not None and reference.app.fast_parts is None
    engines = {
        name: c.get("/models").json()["models"][0]["engine"]
        for name, c in (("fast", fast), ("reference", reference))
    }
    assert engines == {"fast": NumpyEngine.name, "reference": TorchEngine.name}
    many = _observations(12)
    bodies: list[Any] = [
        *({"scenario": "intersection", "observation": o} for o in many),
        {"scenario": "intersection", "observation": obs(), "deterministic": True},
        {"scenario": "intersection", "observations": many},
        {"scenario": "intersection", "observation": obs()[:2]},  # wrong shape
        {"scenario": "merge", "observation": obs()},  # not served
        {"scenario": "intersection", "observations": [obs()]},  # /decide: extra field
        {"scenario": "atlantis"},
        b'{"scenario": "intersection", "observation": [[Infinity]]}',
        b"[" + b"0," * 3000 + b"0]",  # over the body limit
    ]
    for path in ("/decide", "/decide/batch"):
        for body in bodies:
            kw = {"content": body} if isinstance(body, bytes) else {"json": body}
            a, b = fast.post(path, **kw), reference.post(path, **kw)
            assert a.status_code == b.status_code, (path, body, a.text, b.text)
            assert a.headers["content-type"] == b.headers["content-type"]
            ja, jb = a.json(), b.json()
            ja.pop("server_time_ms", None), jb.pop("server_time_ms", None)
            assert _close(ja, jb), (path, body, ja, jb)
    answered = _decision_counts(fast)
    assert answered and answered == _decision_counts(reference)
    errors = [line for line in fast.get("/metrics").text.splitlines() if "errors_total{" in line]
    assert errors == [
        line for line in reference.get("/metrics").text.splitlines() if "errors_total{" in line
    ]
