"""Decode an LLM reply into a decision over the scene's available actions.

The chain (each stage only when the one before found nothing): a JSON object (also inside a
code fence or truncated), then a delimiter line (``Decision: cruise``, ``#### cruise``), then
one available action named in the reply's last lines. An action the scene does not offer is
never returned: the reply is rejected with a reason (the engine then asks once for a repair).

A reply that repeats the prompt is not a decision. Small models echo it back (Gemma 3 270M on
llama.cpp's server did so in 4 of 6 advices), and the prompt names every action, lists the
choices one per line, and its few-shot turns end in decisions. Given the prompt,
``parse_decision`` drops the echo (every line up to the last one copied from the prompt) and
decodes only what the model wrote after it; an echo with nothing after it fails with
``echo=True``, which the engine counts as its own fallback cause.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from typing import Literal

from telldrive.schemas import ACTIONS, ActionName

Stage = Literal["json", "delimiter", "name"]

#: Other names LLMs give the maneuvers (highway-env's own, DiLu's, plain English).
ALIASES: dict[str, ActionName] = {
    "slower": "slow_down",
    "decelerate": "slow_down",
    "brake": "slow_down",
    "yield": "slow_down",
    "idle": "cruise",
    "keep_speed": "cruise",
    "maintain_speed": "cruise",
    "keep_lane": "cruise",
    "faster": "speed_up",
    "accelerate": "speed_up",
    "lane_left": "turn_left",
    "change_lane_left": "turn_left",
    "left_lane_change": "turn_left",
    "lane_right": "turn_right",
    "change_lane_right": "turn_right",
    "right_lane_change": "turn_right",
}
#: Share of the probability mass on the chosen action when the reply gives none usable.
PEAK = 0.8

_ACTION_KEY = re.compile(r'["\']?action["\']?\s*:\s*["\']([A-Za-z_\- ]+)["\']', re.IGNORECASE)
_PROB_PAIR = re.compile(r'["\']([A-Za-z_\- ]+)["\']\s*:\s*([0-9]*\.?[0-9]+(?:[eE][-+]?\d+)?)')
_DELIMITER = re.compile(
    r"^(?:.*?#{4}|\s*\**\s*(?:final\s+)?(?:decision|action|answer)\s*\**\s*[:=\-]+)\s*\**\s*"
    r"[`\"']?([A-Za-z_\- ]+?)[`\"'.*]*\s*$",
    re.IGNORECASE | re.MULTILINE,
)
_NAMES = re.compile(
    r"\b("
    + "|".join(
        re.escape(n).replace("_", r"[_\- ]")
        for n in sorted((*ACTIONS, *ALIASES), key=len, reverse=True)
    )
    + r")\b",
    re.IGNORECASE,
)


@dataclass(frozen=True)
class Decision:
    action: ActionName
    probabilities: dict[ActionName, float]
    stage: Stage


@dataclass(frozen=True)
class ParseFailure:
    reason: str
    #: the reply repeated the prompt and decided nothing after it
    echo: bool = False


#: A reply line counts as copied from the prompt when it equals a prompt line (at least this
#: long, normalized), or is a longer run of the prompt's text.
ECHO_LINE_CHARS = 8
ECHO_RUN_CHARS = 30
#: ... and the reply is an echo when its copied lines reach either bound.
ECHO_MIN_LINES = 3
ECHO_MIN_CHARS = 120


def _norm(line: str) -> str:
    return " ".join(line.strip().lower().split())


def split_echo(reply: str, prompt: str) -> tuple[str, int]:
    """(what the model wrote after echoing ``prompt``, the number of echoed lines); the reply
    unchanged and 0 when it does not repeat the prompt."""
    prompt_lines = {n for ln in prompt.splitlines() if len(n := _norm(ln)) >= ECHO_LINE_CHARS}
    flat = _norm(prompt.replace("\n", " "))
    lines = reply.splitlines()
    copied = []
    for ln in lines:
        n = _norm(ln)
        copied.append(bool(n) and (n in prompt_lines or (len(n) >= ECHO_RUN_CHARS and n in flat)))
    count = sum(copied)
    chars = sum(len(_norm(ln)) for ln, c in zip(lines, copied, strict=True) if c)
    if count < ECHO_MIN_LINES and chars < ECHO_MIN_CHARS:
        return reply, 0
    last = max(i for i, c in enumerate(copied) if c)
    return "\n".join(lines[last + 1 :]), count


def normalize_action(name: str) -> ActionName | None:
    """'Slow Down', 'SLOW-DOWN', 'slow_down', 'IDLE' -> the canonical name; None if unknown."""
    key = re.sub(r"[\s\-]+", "_", name.strip().lower())
    for a in ACTIONS:
        if key == a:
            return a
    return ALIASES.get(key)


def distribution(
    action: ActionName, available: list[ActionName], raw: dict[str, float] | None = None
) -> dict[ActionName, float]:
    """Probabilities over ACTIONS: the reply's, restricted to available actions and renormalized,
    with the chosen action on top; else PEAK on it and the rest spread over the others."""
    probs: dict[ActionName, float] = {a: 0.0 for a in ACTIONS}
    given: dict[ActionName, float] = {}
    for k, v in (raw or {}).items():
        a = normalize_action(k)
        if a in available and isinstance(v, int | float) and 0.0 <= float(v) < float("inf"):
            given[a] = given.get(a, 0.0) + float(v)
    total = sum(given.values())
    if total > 0 and given.get(action, 0.0) >= max(given.values()) - 1e-9:
        for a, v in given.items():
            probs[a] = v / total
        return probs
    others = [a for a in available if a != action]
    probs[action] = PEAK if others else 1.0
    for a in others:
        probs[a] = (1.0 - PEAK) / len(others)
    return probs


def json_objects(text: str) -> list[dict[str, object]]:
    """Every top-level JSON object in the text, last one first."""
    found: list[dict[str, object]] = []
    decoder = json.JSONDecoder()
    i = text.find("{")
    while i != -1:
        try:
            obj, end = decoder.raw_decode(text, i)
        except ValueError:
            i = text.find("{", i + 1)
            continue
        if isinstance(obj, dict):
            found.append(obj)
        i = text.find("{", end)
    return found[::-1]


def _lower_keys(obj: dict[str, object]) -> dict[str, object]:
    return {str(k).lower(): v for k, v in obj.items()}


def _from_json(text: str, available: list[ActionName]) -> Decision | ParseFailure | None:
    for obj in json_objects(text):
        d = _lower_keys(obj)
        name = d.get("action", d.get("decision"))
        if not isinstance(name, str):
            continue
        action = normalize_action(name)
        if action is None:
            return ParseFailure(f"unknown action {name!r}")
        if action not in available:
            return ParseFailure(f"action {action!r} is not available here")
        raw = d.get("probabilities", d.get("probs"))
        probs = raw if isinstance(raw, dict) else None
        return Decision(action, distribution(action, available, probs), "json")
    # Truncated JSON (the reply hit max_tokens): take the action field and the pairs seen so far.
    found = list(_ACTION_KEY.finditer(text)) if "{" in text else []
    if found:
        m = found[-1]
        action = normalize_action(m.group(1))
        if action is None:
            return ParseFailure(f"unknown action {m.group(1)!r}")
        if action not in available:
            return ParseFailure(f"action {action!r} is not available here")
        pairs = {k: float(v) for k, v in _PROB_PAIR.findall(text[m.end() :])}
        return Decision(action, distribution(action, available, pairs), "json")
    return None


def _from_delimiter(text: str, available: list[ActionName]) -> Decision | ParseFailure | None:
    matches = list(_DELIMITER.finditer(text))
    if not matches:
        return None
    name = matches[-1].group(1)
    action = normalize_action(name)
    if action is None:
        return None
    if action not in available:
        return ParseFailure(f"action {action!r} is not available here")
    return Decision(action, distribution(action, available), "delimiter")


def _from_names(text: str, available: list[ActionName]) -> Decision | None:
    """The last line that names exactly one available action (reasoning names them all)."""
    for line in reversed([ln for ln in text.lower().splitlines() if ln.strip()][-3:]):
        named = {a for w in _NAMES.findall(line) if (a := normalize_action(w)) in available}
        if len(named) == 1:
            action = named.pop()
            return Decision(action, distribution(action, available), "name")
        if named:
            return None
    return None


def parse_decision(
    text: str, available: list[ActionName], prompt: str | None = None
) -> Decision | ParseFailure:
    """The decision in an LLM reply, or why there is none. With ``prompt`` (the text the model
    was sent), an echo of it is not read as a decision (``split_echo``)."""
    if not text.strip():
        return ParseFailure("empty reply")
    echoed = 0
    if prompt:
        text, echoed = split_echo(text, prompt)
        if echoed and not text.strip():
            return ParseFailure(
                f"the reply repeats the prompt ({echoed} lines) and decides nothing", echo=True
            )
    for stage in (_from_json, _from_delimiter):
        result = stage(text, available)
        if result is not None:
            return result
    named = _from_names(text, available)
    if named is not None:
        return named
    if echoed:
        return ParseFailure(
            f"the reply repeats the prompt ({echoed} lines) and decides nothing after it",
            echo=True,
        )
    return ParseFailure("no decision found")
