"""Prompt P_t = Retrieval(s_t, M): versioned templates filled from a Scene, memories and lessons.

Templates live in ``telldrive/teachers/prompts/<version>/`` (``string.Template`` syntax, so the
JSON in them needs no escaping). The prompt is a chat: the system part (role, rules, output
format), then each retrieved memory as a real earlier user/assistant turn, then the scene.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from functools import lru_cache
from importlib import resources
from string import Template

from telldrive.driving.text import (
    describe_gap,
    describe_vehicle,
    describe_zones,
    scene_heading,
    time_or_never,
)
from telldrive.schemas import ActionName, Conflict, LessonPublic, MemoryPublic, Scene

Message = dict[str, str]

#: What each maneuver means, for the available-actions section.
ACTION_MEANING: dict[ActionName, str] = {
    "slow_down": "lower the cruise set-point by one step (brake)",
    "cruise": "keep the current set-point and lane",
    "speed_up": "raise the cruise set-point by one step (accelerate)",
    "turn_left": "change to the lane on the left",
    "turn_right": "change to the lane on the right",
}


class PromptError(ValueError):
    """A prompt version that does not exist or misses a template."""


@dataclass(frozen=True)
class Templates:
    version: str
    system: str
    user: Template
    example_answer: Template
    repair: Template
    reflect_system: str
    reflect_user: Template


@lru_cache(maxsize=8)
def load_templates(version: str) -> Templates:
    root = resources.files("telldrive.teachers") / "prompts" / version
    try:
        meta = json.loads((root / "meta.json").read_text())

        def read(name: str) -> str:
            return (root / name).read_text().strip()

        return Templates(
            version=str(meta["version"]),
            system=read("system.txt"),
            user=Template(read("user.txt")),
            example_answer=Template(read("example_answer.txt")),
            repair=Template(read("repair.txt")),
            reflect_system=read("reflect_system.txt"),
            reflect_user=Template(read("reflect_user.txt")),
        )
    except (FileNotFoundError, NotADirectoryError, KeyError, ValueError) as exc:
        raise PromptError(f"prompt version {version!r}: {exc}") from exc


def geometry_section(scene: Scene) -> str:
    g = scene.geometry
    lines = [
        scene_heading(scene),
        f"Road: {g.description}",
        f"Lanes on the ego road: {g.lanes_count}; speed limit {g.speed_limit:.1f} m/s.",
        f"Goal: {g.goal}.",
    ]
    if g.conflict_zones:
        lines.append(f"Conflict zones: {describe_zones(g.conflict_zones)}.")
    else:
        lines.append("Conflict zones: none.")
    return "\n".join(lines)


def ego_section(scene: Scene) -> str:
    e = scene.ego
    parts = [
        f"Lane {e.lane}, position ({e.x:.1f}, {e.y:.1f}), speed {e.speed:.1f} m/s, "
        f"heading {math.degrees(e.heading):.0f} deg, acceleration {e.acceleration:.1f} m/s^2.",
        f"Cruise set-point {e.target_speed:.1f} m/s; reachable set-points: "
        + ", ".join(f"{v:.1f}" for v in e.target_speeds)
        + " m/s.",
    ]
    where = []
    if e.distance_to_goal is not None:
        where.append(f"distance to goal {e.distance_to_goal:.1f} m")
    if e.distance_to_junction is not None:
        where.append(f"distance to the stop line {e.distance_to_junction:.1f} m")
    if e.distance_to_lane_end is not None:
        where.append(f"distance to the end of the acceleration lane {e.distance_to_lane_end:.1f} m")
    if scene.scenario == "merge":
        where.append("on the main road" if e.on_main_road else "still on the acceleration lane")
    if where:
        parts.append("; ".join(where).capitalize() + ".")
    return "\n".join(parts)


def vehicles_section(scene: Scene) -> str:
    if not scene.vehicles:
        return "- none"
    return "\n".join(describe_vehicle(v) for v in scene.vehicles)


def gaps_section(scene: Scene) -> str:
    if not scene.gaps:
        return "- none reported"
    return "\n".join(describe_gap(g) for g in scene.gaps)


def _ttcp_line(vid: int, c: Conflict) -> str:
    delta = "n/a" if c.delta_ttcp is None else f"{c.delta_ttcp:+.1f} s"
    who = ""
    if c.delta_ttcp is not None and c.kind == "crossing":
        who = " (ego first)" if c.delta_ttcp > 0 else " (vehicle first)"
    return (
        f"- Vehicle {vid} [{c.kind}]: TTCP ego {time_or_never(c.ttcp_ego)}, "
        f"other {time_or_never(c.ttcp_other)}, tau {time_or_never(c.ttcp)}, "
        f"delta TTCP {delta}{who}, danger {c.danger.upper()}"
    )


def ttcp_section(scene: Scene) -> str:
    rows = [(v.id, v.conflict) for v in scene.vehicles if v.conflict is not None]
    rows.sort(key=lambda r: math.inf if r[1].ttcp is None else r[1].ttcp)
    lines = [_ttcp_line(vid, c) for vid, c in rows] or ["- no vehicle conflicts with the ego path"]
    lines.append(f"Minimum TTCP (tau_min): {time_or_never(scene.tau_min)}.")
    return "\n".join(lines)


def actions_section(scene: Scene) -> str:
    return "\n".join(f"- {a}: {ACTION_MEANING[a]}" for a in scene.available_actions)


def lessons_section(lessons: list[LessonPublic]) -> str:
    if not lessons:
        return "- none yet"
    order = {"constraint": 0, "prompt": 1, "policy": 2}
    ranked = sorted(lessons, key=lambda x: (order[x.kind], x.id))
    return "\n".join(f"- [{x.kind}] {x.text}" for x in ranked)


def decision_json(action: ActionName, probabilities: dict[str, float]) -> str:
    return json.dumps({"action": action, "probabilities": probabilities}, separators=(", ", ": "))


def user_message(templates: Templates, scene: Scene, lessons: list[LessonPublic]) -> str:
    return templates.user.substitute(
        geometry=geometry_section(scene),
        ego=ego_section(scene),
        vehicles=vehicles_section(scene),
        gaps=gaps_section(scene),
        ttcp=ttcp_section(scene),
        actions=actions_section(scene),
        lessons=lessons_section(lessons),
        action_list=", ".join(scene.available_actions),
    )


def _few_shot(templates: Templates, memory: MemoryPublic) -> list[Message]:
    outcome = "ended in a crash" if memory.crashed else f"reward {memory.reward:.2f}, no crash"
    decision = decision_json(memory.action, {memory.action: 1.0})
    answer = templates.example_answer.substitute(
        reasoning=memory.reasoning.strip() or f"The safe choice here was {memory.action}.",
        outcome=outcome,
        decision=decision,
        action=memory.action,
    )
    return [
        {"role": "user", "content": f"## Earlier scene\n{memory.scene_text.strip()}"},
        {"role": "assistant", "content": answer},
    ]


def build_messages(
    templates: Templates,
    scene: Scene,
    memories: list[MemoryPublic],
    lessons: list[LessonPublic],
) -> list[Message]:
    """System part, few-shot turns (memories that did not crash), then the current scene."""
    messages: list[Message] = [{"role": "system", "content": templates.system}]
    for m in memories:
        if not m.crashed:  # a crash is no example to follow (DiLu stored those next to fixes)
            messages += _few_shot(templates, m)
    messages.append({"role": "user", "content": user_message(templates, scene, lessons)})
    return messages


def repair_message(templates: Templates, scene: Scene, reason: str) -> Message:
    return {
        "role": "user",
        "content": templates.repair.substitute(
            reason=reason, action_list=", ".join(scene.available_actions)
        ),
    }
