"""Prompt snapshots for a fixed scene per scenario, and what a user of the prompt relies on.

Regenerate the snapshots after an intended template change with
``UPDATE_SNAPSHOTS=1 .venv/bin/pytest tests/teachers/test_prompt.py`` (then bump the version
folder if the change alters decisions).
"""

from __future__ import annotations

import json
import os
from datetime import UTC, datetime
from pathlib import Path

import pytest

from telldrive.schemas import SCENARIOS, LessonPublic, MemoryPublic, Scene
from telldrive.teachers.prompt import PromptError, build_messages, load_templates

FIXTURES = Path(__file__).parent / "fixtures"
SNAPSHOTS = Path(__file__).parent / "snapshots"
WHEN = datetime(2026, 1, 1, tzinfo=UTC)


def scene(scenario: str) -> Scene:
    return Scene.model_validate_json((FIXTURES / f"scene_{scenario}.json").read_text())


def memory(mid: int, scenario: str, action: str, crashed: bool = False) -> MemoryPublic:
    return MemoryPublic(
        id=mid,
        scenario=scenario,  # type: ignore[arg-type]
        z=[0.0],
        scene_text=f"Scenario: {scenario}. A crossing car arrives 1.0 s before the ego vehicle.",
        action=action,  # type: ignore[arg-type]
        reasoning=f"The other vehicle reaches the conflict point first, so {action}.",
        reward=0.5,
        crashed=crashed,
        omega=0.4,
        source="seed",
        seed=1,
        episode=2,
        created_at=WHEN,
        updated_at=WHEN,
        last_hit_at=None,
        hit_count=0,
    )


def lesson(lid: int, scenario: str, kind: str, text: str) -> LessonPublic:
    return LessonPublic(
        id=lid,
        scenario=scenario,  # type: ignore[arg-type]
        kind=kind,  # type: ignore[arg-type]
        text=text,
        episode=3,
        active=True,
        created_at=WHEN,
        updated_at=WHEN,
    )


def messages_for(scenario: str) -> list[dict[str, str]]:
    memories = [memory(1, scenario, "slow_down"), memory(2, scenario, "speed_up", crashed=True)]
    lessons = [
        lesson(5, scenario, "policy", "Prefer slow_down over speed_up near a crossing car."),
        lesson(4, scenario, "constraint", "When the minimum TTCP is under 3 s, do not speed_up."),
    ]
    return build_messages(load_templates("v1"), scene(scenario), memories, lessons)


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_prompt_matches_snapshot(scenario: str) -> None:
    got = json.dumps(messages_for(scenario), indent=1) + "\n"
    path = SNAPSHOTS / f"prompt_v1_{scenario}.json"
    if os.environ.get("UPDATE_SNAPSHOTS"):
        SNAPSHOTS.mkdir(exist_ok=True)
        path.write_text(got)
    assert got == path.read_text(), f"prompt changed; see the docstring to update {path.name}"


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_prompt_has_the_papers_sections_and_the_scenes_actions(scenario: str) -> None:
    msgs = messages_for(scenario)
    system, user = msgs[0]["content"], msgs[-1]["content"]
    assert msgs[0]["role"] == "system" and msgs[-1]["role"] == "user"
    for words in ("Collision severity", "short term", "Wider traffic", '{"action"'):
        assert words in system
    for section in (
        "## Scenario and road geometry",
        "## Ego state",
        "## Surrounding vehicles",
        "## TTCP per vehicle",
        "## Available actions",
        "## Lessons and constraints",
    ):
        assert section in user
    actions = user.split("## Available actions")[1].split("##")[0]
    s = scene(scenario)
    for a in ("slow_down", "cruise", "speed_up", "turn_left", "turn_right"):
        assert (f"- {a}:" in actions) == (a in s.available_actions)


def test_memories_are_real_earlier_turns_and_crashes_are_not_examples() -> None:
    msgs = messages_for("intersection")
    roles = [m["role"] for m in msgs]
    assert roles == ["system", "user", "assistant", "user"]  # the crashed memory is left out
    assert '{"action": "slow_down"' in msgs[2]["content"]
    assert "speed_up" not in msgs[2]["content"]


def test_constraints_come_first_among_lessons() -> None:
    user = messages_for("highway")[-1]["content"]
    block = user.split("## Lessons and constraints")[1]
    assert block.index("[constraint]") < block.index("[policy]")


def test_ttcp_section_lists_danger_levels_and_who_arrives_first() -> None:
    user = messages_for("intersection")[-1]["content"]
    ttcp = user.split("## TTCP per vehicle")[1].split("##")[0]
    assert "danger HIGH" in ttcp and "(vehicle first)" in ttcp and "tau_min" in ttcp


def test_unknown_prompt_version_is_refused() -> None:
    with pytest.raises(PromptError):
        load_templates("v999")


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_the_small_prompt_asks_for_one_line_and_keeps_the_risk(scenario: str) -> None:
    """The version for models of a few 100M parameters (docs/llm.md): no chain of thought, the
    same TTCP, gaps and lessons, the few-shots in its own answer format, a third of the size."""
    memories = [memory(1, scenario, "slow_down")]
    lessons = [lesson(4, scenario, "constraint", "When the minimum TTCP is under 3 s, slow down.")]
    small = build_messages(load_templates("small"), scene(scenario), memories, lessons)
    full = build_messages(load_templates("v1"), scene(scenario), memories, lessons)
    user = small[-1]["content"]
    assert user.endswith("Answer with one line: Decision: <action>")
    assert "tau_min" in user and "When the minimum TTCP is under 3 s" in user
    assert f"Choose one of: {', '.join(scene(scenario).available_actions)}." in user
    assert "step by step" not in small[0]["content"]
    assert [m["content"] for m in small if m["role"] == "assistant"] == ["Decision: slow_down"]
    size = sum(len(m["content"]) for m in small)
    assert size < 0.5 * sum(len(m["content"]) for m in full)
