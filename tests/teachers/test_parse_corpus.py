"""The parser against recorded, messy LLM replies (gpt-4o-mini style: prose, then a decision).

Every reply ends as a valid Advice: decoded replies as ``llm``; the rest after one repair
request, or as a ``fallback`` to the rule teacher with the cause.
"""

from __future__ import annotations

import asyncio
import json
from pathlib import Path
from typing import Any

import pytest
from prometheus_client import generate_latest

from telldrive.schemas import Advice, Scene
from telldrive.teachers.config import EngineConfig
from telldrive.teachers.engine import TeacherEngine
from telldrive.teachers.parse import Decision, ParseFailure, normalize_action, parse_decision

FIXTURES = Path(__file__).parent / "fixtures"
CORPUS = json.loads((FIXTURES / "llm_replies.json").read_text())
SCENE = Scene.model_validate_json((FIXTURES / "scene_intersection.json").read_text())


class ScriptedLLM:
    """Stands in for the HTTP backend: answers from a list, records the prompts."""

    def __init__(self, *replies: str) -> None:
        self.replies = list(replies)
        self.calls: list[list[dict[str, str]]] = []

    async def chat(self, messages: list[dict[str, str]]) -> str:
        self.calls.append(messages)
        return self.replies.pop(0) if len(self.replies) > 1 else self.replies[0]


def engine_with(llm: Any) -> TeacherEngine:
    return TeacherEngine(EngineConfig(backend="openai", cache_size=0), llm=llm)


def valid_for_scene(advice: Advice, scene: Scene) -> None:
    assert advice.action in scene.available_actions
    for a, p in advice.probabilities.items():
        assert p == 0.0 or a in scene.available_actions
    assert abs(sum(advice.probabilities.values()) - 1.0) < 1e-6
    assert max(advice.probabilities, key=lambda a: advice.probabilities[a]) == advice.action


@pytest.mark.parametrize("case", CORPUS["replies"], ids=[c["name"] for c in CORPUS["replies"]])
def test_corpus_reply_is_decoded_or_rejected_with_a_reason(case: dict[str, Any]) -> None:
    result = parse_decision(case["reply"], CORPUS["available"], CORPUS["prompt"])
    if case["expect"] is None:
        assert isinstance(result, ParseFailure) and result.reason
        assert result.echo == (case.get("cause") == "echo")
    else:
        assert isinstance(result, Decision)
        assert (result.action, result.stage) == (case["expect"], case["stage"])
        assert result.action in CORPUS["available"]
        assert abs(sum(result.probabilities.values()) - 1.0) < 1e-6


@pytest.mark.parametrize("case", CORPUS["replies"], ids=[c["name"] for c in CORPUS["replies"]])
def test_every_corpus_reply_ends_as_a_valid_advice(case: dict[str, Any]) -> None:
    llm = ScriptedLLM(case["reply"])  # the repair request gets the same reply again
    advice = asyncio.run(engine_with(llm).advise_one(SCENE))
    valid_for_scene(advice, SCENE)
    assert advice.prompt_version == "v1"
    if case["expect"] is not None:
        assert advice.source == "llm" and advice.action == case["expect"]
        assert len(llm.calls) == 1
    else:
        cause = case.get("cause", "unparseable")
        assert advice.source == "fallback" and advice.detail.startswith(f"{cause}:")
        assert len(llm.calls) == 2  # one repair request, no more


def test_an_echo_without_the_prompt_would_be_read_as_a_decision() -> None:
    """Why the engine passes the prompt: the echo's last line names one listed action."""
    case = next(c for c in CORPUS["replies"] if c["name"] == "echo_cut_after_a_listed_choice")
    blind = parse_decision(case["reply"], CORPUS["available"])
    assert isinstance(blind, Decision) and blind.stage == "name"
    seen = parse_decision(case["reply"], CORPUS["available"], CORPUS["prompt"])
    assert isinstance(seen, ParseFailure) and seen.echo and "repeats the prompt" in seen.reason


def test_echo_fallbacks_are_counted_under_their_own_cause() -> None:
    from services.teacher.metrics import TeacherMetrics

    echo = next(c for c in CORPUS["replies"] if c["name"] == "echo_of_the_whole_prompt")
    metrics = TeacherMetrics()
    engine = TeacherEngine(
        EngineConfig(backend="openai", cache_size=0),
        metrics=metrics,
        llm=ScriptedLLM(echo["reply"]),
    )
    advice = asyncio.run(engine.advise_one(SCENE))
    assert advice.source == "fallback" and advice.detail.startswith("echo:")
    text = generate_latest(metrics.registry).decode()
    assert 'telldrive_teacher_fallbacks_total{cause="echo"} 1.0' in text


def test_model_probabilities_are_kept_and_renormalized() -> None:
    reply = CORPUS["replies"][0]["reply"]  # 0.85 / 0.12 / 0.03
    d = parse_decision(reply, ["cruise", "speed_up", "slow_down"])
    assert isinstance(d, Decision)
    assert d.probabilities["slow_down"] == pytest.approx(0.85)
    assert d.probabilities["turn_left"] == 0.0


def test_probabilities_that_contradict_the_action_are_replaced() -> None:
    reply = '{"action": "cruise", "probabilities": {"cruise": 0.1, "slow_down": 0.9}}'
    d = parse_decision(reply, ["cruise", "slow_down"])
    assert isinstance(d, Decision) and d.action == "cruise"
    assert d.probabilities["cruise"] > d.probabilities["slow_down"]


def test_a_repair_request_recovers_an_unavailable_action() -> None:
    llm = ScriptedLLM(
        '{"action": "turn_left"}',
        '{"action": "slow_down", "probabilities": {"slow_down": 0.9, "cruise": 0.1}}',
    )
    advice = asyncio.run(engine_with(llm).advise_one(SCENE))
    assert advice.source == "llm" and advice.action == "slow_down"
    repair = llm.calls[1][-1]["content"]
    assert "turn_left" in repair and "not available" in repair
    assert "cruise, speed_up, slow_down" in repair


@pytest.mark.parametrize(
    ("name", "expected"),
    [("Slow Down", "slow_down"), ("SPEED-UP", "speed_up"), ("faster", "speed_up"), ("x", None)],
)
def test_action_names_are_normalized(name: str, expected: str | None) -> None:
    assert normalize_action(name) == expected
