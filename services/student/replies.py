"""What /decide answers, as JSON bytes: the ``Replies`` protocol and the reference writer.

``ModelReplies`` is the readable reference: it builds a ``DecideResponse`` and lets pydantic
serialize it. The default with ``fast_path`` on is the speed layer's template
(services/student/fast/replies.py), which writes the same JSON, tested equal.
"""

from __future__ import annotations

from typing import Protocol

from services.student.engine import Decision
from telldrive.schemas import DecideResponse


class Replies(Protocol):
    """The reply writer of one served model (scenario, version and action names fixed)."""

    def decide(self, d: Decision, deterministic: bool, server_time_ms: float) -> bytes:
        """A ``DecideResponse`` as JSON. Every number is finite (``decide_one`` checks)."""
        ...


class ModelReplies:
    """A ``DecideResponse``, validated and serialized by pydantic."""

    def __init__(self, scenario: str, version: int, action_names: tuple[str, ...]) -> None:
        self.scenario, self.version, self.action_names = scenario, version, action_names

    def decide(self, d: Decision, deterministic: bool, server_time_ms: float) -> bytes:
        reply = DecideResponse.model_validate(
            {
                "action": d.action,
                "action_name": self.action_names[d.action],
                "probabilities": dict(zip(self.action_names, d.probabilities, strict=True)),
                "value": d.value,
                "scenario": self.scenario,
                "model_version": self.version,
                "deterministic": deterministic,
                "server_time_ms": server_time_ms,
            }
        )
        return reply.model_dump_json().encode()
