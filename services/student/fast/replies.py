"""The /decide reply as a %-format: the keys and constants written once per model.

Writes what ``json.dumps`` of the ``DecideResponse`` fields writes (tests check both that and
the reference writer, services/student/replies.py), in a fraction of pydantic's time.
"""

from __future__ import annotations

import json

from services.student.engine import Decision


class ReplyTemplate:
    """``DecideResponse`` JSON from a format of action, action name (JSON), probabilities,
    value, deterministic (JSON) and server time."""

    def __init__(self, scenario: str, version: int, action_names: tuple[str, ...]) -> None:
        keys = [json.dumps(n).replace("%", "%%") for n in action_names]
        probs = ", ".join(f"{k}: %r" for k in keys)
        scenario_json = json.dumps(scenario).replace("%", "%%")
        self.format = (
            f'{{"action": %d, "action_name": %s, "probabilities": {{{probs}}}, "value": %r, '
            f'"scenario": {scenario_json}, "model_version": {version:d}, "deterministic": %s, '
            f'"server_time_ms": %r}}'
        )
        self.names_json = tuple(json.dumps(n) for n in action_names)

    def decide(self, d: Decision, deterministic: bool, server_time_ms: float) -> bytes:
        """Every number is a finite Python float or int here (``decide_one`` checks)."""
        text = self.format % (
            d.action,
            self.names_json[d.action],
            *d.probabilities,
            d.value,
            "true" if deterministic else "false",
            server_time_ms,
        )
        return text.encode()
