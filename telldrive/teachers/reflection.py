"""The Reflective Evaluator: Omega per step, the flagged segment, {Delta Policy, Delta Prompt,
Delta Constraint} from the backend, written back to the memory service.

Omega(s_t, a_t) = max(1 / tau_min(s_t), beta * 1{infraction_t}); an episode with
max_t Omega >= delta is flagged, and the ``reflect_window`` steps up to the riskiest one are
reviewed. The rule backend reflects deterministically: the constraint is derived from the TTCP
at the mistake, and the corrected action is the expert's (never the one that was taken).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass

from pydantic import ValidationError

from telldrive.driving.risk import omega
from telldrive.driving.scene import scene_features
from telldrive.driving.text import describe_scene
from telldrive.memory_client import MemoryServiceError
from telldrive.schemas import (
    ActionName,
    AdviceSource,
    Correction,
    LessonCreate,
    LessonKind,
    MemoryCreate,
    Reflection,
    ReflectRequest,
    ReflectResponse,
    Scene,
)
from telldrive.teachers.backends import BackendError
from telldrive.teachers.engine import TeacherEngine
from telldrive.teachers.parse import json_objects
from telldrive.teachers.prompt import ttcp_section
from telldrive.teachers.rule import RuleTeacher

#: Preference when the expert agrees with the action that went wrong.
CAUTIOUS: tuple[ActionName, ...] = ("slow_down", "cruise", "turn_right", "turn_left", "speed_up")


class ReflectionUnavailable(RuntimeError):
    """The memory service is not configured or not reachable: nothing can be written."""


@dataclass(frozen=True)
class Segment:
    first: int
    last: int
    peak: int


def omegas(request: ReflectRequest, beta: float) -> list[float]:
    out = []
    for scene, infraction in zip(request.scenes, request.infractions, strict=True):
        tau = math.inf if scene.tau_min is None else scene.tau_min
        out.append(omega(tau, infraction, beta))
    return out


def flagged_segment(values: list[float], delta: float, window: int) -> Segment | None:
    peak = max(range(len(values)), key=lambda i: values[i])
    if values[peak] < delta:
        return None
    return Segment(max(0, peak - window + 1), peak, peak)


def corrected_action(expert: RuleTeacher, scene: Scene, taken: ActionName) -> ActionName:
    """What should have been done instead of ``taken``: the expert's action, or the most
    cautious other one when the expert agrees with the mistake."""
    expert_action = expert.advise_one(scene).action
    if expert_action != taken:
        return expert_action
    return next((a for a in CAUTIOUS if a in scene.available_actions and a != taken), taken)


def rule_reflection(engine: TeacherEngine, request: ReflectRequest, seg: Segment) -> Reflection:
    scene, taken = request.scenes[seg.peak], request.actions[seg.peak]
    fix = corrected_action(engine.rule, scene, taken)
    tau = scene.tau_min
    critical = [v for v in scene.vehicles if v.conflict is not None and v.conflict.ttcp is not None]
    critical.sort(key=lambda v: v.conflict.ttcp if v.conflict and v.conflict.ttcp else 0.0)
    first = critical[0] if critical else None
    who = (
        f"vehicle {first.id} ({first.conflict.kind})"
        if first is not None and first.conflict is not None
        else "traffic"
    )
    crashed = request.infractions[seg.peak]
    what = "ended in an infraction" if crashed else "came close to a conflict"
    if tau is not None:
        threshold = max(1.0, math.ceil(tau + 1.0))
        constraint = (
            f"In {request.scenario}, when the minimum TTCP is under {threshold:.0f} s, "
            f"do not {taken}; prefer {fix}."
        )
        risk = f"minimum TTCP {tau:.1f} s with {who}"
    else:
        constraint = f"In {request.scenario}, do not {taken} in the situation of step {seg.peak}."
        risk = "no measured conflict (the infraction alone)"
    corrections = [
        Correction(
            step=i, action=corrected_action(engine.rule, request.scenes[i], request.actions[i])
        )
        for i in range(seg.first, seg.last + 1)
        if request.infractions[i] or i == seg.peak
    ]
    return Reflection(
        analysis=(
            f"Step {seg.peak} {what}: the ego vehicle chose {taken} at {risk}. "
            f"The expert would have chosen {fix}."
        ),
        delta_policy=f"Prefer {fix} over {taken} when {who} is this close in time.",
        delta_prompt=(
            f"Before choosing {taken}, check the TTCP of every crossing or leading vehicle "
            "and keep at least one second of margin."
        ),
        delta_constraint=constraint,
        corrections=corrections,
    )


def _steps_text(request: ReflectRequest, seg: Segment, values: list[float]) -> str:
    blocks = []
    for i in range(seg.first, seg.last + 1):
        s = request.scenes[i]
        blocks.append(
            f"### Step {i} (t = {s.time:.1f} s): action {request.actions[i]}, reward "
            f"{request.rewards[i]:.2f}, infraction {'yes' if request.infractions[i] else 'no'}, "
            f"Omega {values[i]:.2f}\nAvailable actions: {', '.join(s.available_actions)}\n"
            f"Ego speed {s.ego.speed:.1f} m/s.\n{ttcp_section(s)}"
        )
    return "\n\n".join(blocks)


def _valid_llm_reflection(text: str, request: ReflectRequest, seg: Segment) -> Reflection:
    for obj in json_objects(text):
        if "analysis" not in obj:
            continue
        corrections = obj.get("corrections") or []
        obj = {**obj, "corrections": corrections if isinstance(corrections, list) else []}
        reflection = Reflection.model_validate(obj)
        kept = [
            c
            for c in reflection.corrections
            if seg.first <= c.step <= seg.last
            and c.action in request.scenes[c.step].available_actions
            and c.action != request.actions[c.step]
        ]
        return reflection.model_copy(update={"corrections": kept})
    raise ValueError("no JSON object with an analysis")


async def reflect(engine: TeacherEngine, request: ReflectRequest) -> ReflectResponse:
    s = engine.config
    beta = request.beta or s.beta
    delta = request.delta or s.delta
    values = omegas(request, beta)
    seg = flagged_segment(values, delta, s.reflect_window)
    max_omega = max(values)
    if seg is None:
        engine.metrics.reflections.labels(outcome="clean").inc()
        return ReflectResponse(flagged=False, omega=values, max_omega=max_omega, delta=delta)
    if engine.memory is None:
        raise ReflectionUnavailable("no memory service configured (TELLDRIVE_TEACHER_MEMORY_URL)")
    engine.metrics.reflections.labels(outcome="flagged").inc()
    reflection, source, detail = await _reflection(engine, request, seg, values)
    if not reflection.corrections:  # the LLM gave none usable: the expert's for the peak
        fallback = rule_reflection(engine, request, seg).corrections
        reflection = reflection.model_copy(update={"corrections": fallback})
    lessons = []
    try:
        deltas: list[tuple[LessonKind, str | None]] = [
            ("constraint", reflection.delta_constraint),
            ("prompt", reflection.delta_prompt),
            ("policy", reflection.delta_policy),
        ]
        for kind, text in deltas:
            if text and text.strip():
                lesson = LessonCreate(
                    scenario=request.scenario, kind=kind, text=text.strip(), episode=request.episode
                )
                lessons.append(await engine.memory.add_lesson(lesson))
        records = [
            MemoryCreate(
                scenario=request.scenario,
                z=scene_features(request.scenes[c.step]).tolist(),
                scene_text=describe_scene(request.scenes[c.step]),
                action=c.action,  # the corrected action, never the one that caused the crash
                reasoning=(c.reason or reflection.analysis)[:2000],
                reward=0.0,
                crashed=False,
                omega=values[c.step],
                source="reflection",
                seed=request.seed,
                episode=request.episode,
            )
            for c in reflection.corrections
        ]
        written = await engine.memory.add(records) if records else None
    except MemoryServiceError as exc:
        raise ReflectionUnavailable(f"memory service: {exc}") from exc
    engine.forget_lessons(request.scenario)
    return ReflectResponse(
        flagged=True,
        segment=[seg.first, seg.last],
        reflection=reflection,
        source=source,
        detail=detail,
        lessons=lessons,
        memory_ids=[r.id for r in written.results] if written else [],
        prompt_version=engine.prompt_version,
        omega=values,
        max_omega=max_omega,
        delta=delta,
    )


async def _reflection(
    engine: TeacherEngine, request: ReflectRequest, seg: Segment, values: list[float]
) -> tuple[Reflection, AdviceSource, str | None]:
    if engine.llm is None:
        return rule_reflection(engine, request, seg), "rule", None
    t = engine.templates
    user = t.reflect_user.substitute(
        scenario=request.scenario,
        first=seg.first,
        last=seg.last,
        delta=f"{request.delta or engine.config.delta:g}",
        steps=_steps_text(request, seg, values),
    )
    messages = [{"role": "system", "content": t.reflect_system}, {"role": "user", "content": user}]
    try:
        reply = await engine.llm.chat(messages)
        return _valid_llm_reflection(reply, request, seg), "llm", None
    except BackendError as exc:
        cause, why = exc.cause, exc.message
    except (ValueError, ValidationError) as exc:
        cause, why = "unparseable", json.dumps(str(exc))[:300]
    engine.metrics.fallbacks.labels(cause=cause).inc()
    return rule_reflection(engine, request, seg), "fallback", f"{cause}: {why}"
