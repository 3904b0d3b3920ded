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


def prompt_versions() -> list[str]:
    """The prompt versions shipped in telldrive/teachers/prompts/ (each a folder with
    meta.json): here, below the training config that validates a version's name and the
    teacher's config that imports the scenarios' envs to validate its own."""
    from importlib import resources

    root = resources.files("telldrive.teachers") / "prompts"
    return sorted(p.name for p in root.iterdir() if (p / "meta.json").is_file())
