"""The /decide work, from raw body bytes to reply bytes; no HTTP here (routers and the fast path
both call it, and map its exceptions through ``errors.reply_for``).

The body is parsed by pydantic straight from the bytes (``model_validate_json``, in Rust) and
the reply is serialized without a second validation: for a network this small the framework's
share of a decision is most of it (bench/decide_latency.py).
"""

from __future__ import annotations

import time
from typing import Any, TypeVar

from pydantic import BaseModel, ValidationError

from services.student.metrics import StudentMetrics
from services.student.serving import BadObservation, Decision, LoadedModel, ModelSet
from telldrive.driving.observation import scene_to_observation
from telldrive.schemas import (
    BatchRequest,
    BatchResponse,
    DecideRequest,
    DecisionPublic,
)

M = TypeVar("M", bound=BaseModel)


class InvalidBody(ValueError):
    """The body does not parse or validate (422); ``errors`` as pydantic lists them."""

    def __init__(self, errors: list[dict[str, Any]]) -> None:
        super().__init__("invalid body")
        self.errors = errors


class BodyTooLarge(ValueError):
    """The body is over the configured limit (413)."""


def parse(model: type[M], raw: bytes) -> M:
    try:
        return model.model_validate_json(raw)
    except ValidationError as exc:
        errors = exc.errors(include_url=False, include_input=False, include_context=False)
        raise InvalidBody([{**e, "loc": ("body", *e["loc"])} for e in errors]) from None


def _public(model: LoadedModel, d: Decision) -> dict[str, Any]:
    names = model.action_names
    return {
        "action": d.action,
        "action_name": names[d.action],
        "probabilities": dict(zip(names, d.probabilities, strict=True)),
        "value": d.value,
    }


def decide_json(models: ModelSet, metrics: StudentMetrics, raw: bytes, t0: float) -> bytes:
    """One decision; ``t0`` (perf_counter) is when the request arrived, for server_time_ms."""
    body = parse(DecideRequest, raw)
    model = models.get(body.scenario)  # this request stays on this model, reload or not
    if body.observation is not None:
        obs: Any = body.observation
    else:
        assert body.scene is not None  # the request validator guarantees one of them
        obs = scene_to_observation(body.scene, model.ego_state)
    decision = models.decide_one(model, obs, body.deterministic)
    elapsed = time.perf_counter() - t0
    reply = model.replies.decide(decision, body.deterministic, elapsed * 1e3)
    metrics.decisions.record("decide", body.scenario, model.version_label, 1, elapsed)
    return reply


def batch_json(
    models: ModelSet, metrics: StudentMetrics, max_batch: int, raw: bytes, t0: float
) -> bytes:
    body = parse(BatchRequest, raw)
    if len(body.observations) > max_batch:
        raise BadObservation(
            f"observations: at most {max_batch} per batch, got {len(body.observations)}",
            "validation",
        )
    model = models.get(body.scenario)
    decisions = models.decide_batch(model, body.observations, body.deterministic)
    elapsed = time.perf_counter() - t0
    reply = BatchResponse.model_construct(
        scenario=body.scenario,
        model_version=model.version,
        deterministic=body.deterministic,
        decisions=[DecisionPublic.model_construct(**_public(model, d)) for d in decisions],
        server_time_ms=elapsed * 1e3,
    )
    metrics.decisions.record("batch", body.scenario, model.version_label, len(decisions), elapsed)
    return reply.model_dump_json().encode()
