"""The names every layer shares (scenarios, algorithms, teachers): a leaf module, so that the
training config and the client schemas both take them from here."""

from __future__ import annotations

from typing import Literal

ScenarioName = Literal["intersection", "merge", "highway"]
SCENARIOS: tuple[ScenarioName, ...] = ("intersection", "merge", "highway")

Algo = Literal["la-ppo", "a-ppo", "v-ppo"]
#: rule: the in-process expert; remote: the teacher service over its Redis Streams queue; llm:
#: an OpenAI-compatible endpoint, in-process (telldrive.teachers.llm).
TeacherName = Literal["rule", "predictive", "remote", "llm"]
