"""The rule-based expert teacher: the offline default, and the fallback of the LLM teacher.

It reasons over the Scene the way the paper's prompt asks the LLM to:

1. collision severity: for each candidate maneuver, predict the ego motion (the cruise
   controller of highway-env's MDPVehicle, repeated for the horizon) and check, for every
   conflict in the scene, whether the ego vehicle and the other vehicle would occupy the
   conflict point at the same time (crossing), or whether a gap would shrink below a safe
   headway (following, behind);
2. short- and long-term consequences: progress towards the goal, time left, speed;
3. traffic rules: yield to vehicles that reach the conflict point first; keep a safe gap;
   change lanes only into a gap that is safe on both sides.

The maneuver with the best score wins; the reasoning is written out as text.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from telldrive.driving.scene import scene_features
from telldrive.schemas import (
    ACTIONS,
    ActionName,
    Advice,
    Conflict,
    LaneGap,
    Scene,
    SearchHit,
    SearchRequest,
    SearchResponse,
)
from telldrive.teachers.params import DEFAULT_PARAMS, PARAM_NAMES, PREDICTIVE_PARAMS, RuleParams

log = logging.getLogger("telldrive.teacher.rule")

TAU_ACC = 0.6  # [s] highway-env ControlledVehicle speed controller time constant
DT = 0.1  # [s] prediction step
HORIZON = 6.0  # [s]
DECISION_PERIOD = 1.0  # [s] one policy step
YIELD_REACH = 10.0  # [m] RuleParams.yield_speed applies this close to the conflict point
LONGITUDINAL: tuple[ActionName, ...] = ("speed_up", "cruise", "slow_down")
#: Memory: a past scene counts as "the same situation" from this cosine similarity of the scene
#: keys z (``scene_features``) on; at most ``MEMORY_K`` such scenes are read per decision. On
#: 30 intersection episodes, a scene's nearest scene of another episode has a median similarity
#: of 0.89 and a 90th percentile of 0.95 (merge: 0.987 and 0.998).
MEMORY_SIMILARITY = 0.95
MEMORY_K = 5
#: Score taken from an action that ended in a crash in a similar scene: as much as 1.25 s of
#: missing separation, so that only a clearly worse alternative is preferred to it.
BAD_PENALTY = 25.0
#: Score given to the action that reflection corrected a similar scene to: more than any
#: preference (0 to 1), less than 0.1 s of missing separation: it never overrides safety.
CORRECTED_BONUS = 1.5
#: Score given to the action that a replay of a similar scene's failed episode verified
#: (``telldrive.teachers.hindsight``): as much as 3 s of missing separation. The replay is what
#: happened in that scene; the rules' separation is a constant-speed prediction, which rated
#: every action unsafe at the points of no return measured (2-4 s missing). Hindsight records
#: enter the teacher only through the loop's validation, which rolls back a batch that lowers
#: success on the validation seeds.
HINDSIGHT_BONUS = 60.0
#: The action taken when the rules assess none of the available ones: the least committing first.
FALLBACK_ORDER: tuple[ActionName, ...] = (
    "cruise",
    "slow_down",
    "speed_up",
    "turn_right",
    "turn_left",
)


class SceneMemory(Protocol):
    """What the rule teacher reads memory through: ``telldrive.memory.MemoryStore`` in-process,
    or ``telldrive.memory_client.MemoryClient`` for a memory service."""

    def search(self, request: SearchRequest) -> SearchResponse: ...


@dataclass
class _Scored:
    scores: dict[ActionName, float]
    notes: dict[str, str]
    #: per action, the rule that set how much it is wanted
    rules: dict[str, str]
    preference: dict[ActionName, float]
    #: per action, what memory did to it
    memory: dict[str, str] = field(default_factory=dict)


def similar_scenes(
    memory: SceneMemory, scene: Scene, similarity: float = MEMORY_SIMILARITY
) -> Sequence[SearchHit] | None:
    """The ``MEMORY_K`` past scenes at least ``similarity`` similar to ``scene`` (cosine of
    ``scene_features``), most similar first; None when the memory fails (logged: the teacher
    then advises without memory)."""
    request = SearchRequest(
        scenario=scene.scenario,
        z=scene_features(scene).tolist(),
        k=MEMORY_K,
        min_similarity=similarity,
    )
    try:
        return memory.search(request).hits
    except Exception as exc:  # any failure degrades to memory-less advice
        log.warning("memory search failed, advising without memory: %s", exc)
        return None


class UnadvisableScene(ValueError):
    """A Scene that validates but that the rule teacher cannot reason over (a 422, not a 500)."""


@dataclass(frozen=True)
class Plan:
    action: ActionName
    t: np.ndarray  # [s]
    s: np.ndarray  # travelled arc length [m]
    v: np.ndarray  # speed [m/s]


@dataclass(frozen=True)
class Assessment:
    action: ActionName
    violation: float  # 0 = safe; > 0 = seconds (or metres / 5) of missing separation
    worst: str  # the conflict that limits this action
    progress: float  # metres travelled over the horizon
    #: the limiting conflict's kind ("crossing", "following", "behind") and the other
    #: vehicle's speed [m/s]; None without a violation
    worst_kind: str | None = None
    worst_speed: float | None = None


def _speed_index(speed: float, speeds: list[float]) -> int:
    lo, hi = speeds[0], speeds[-1]
    x = (speed - lo) / (hi - lo) if hi > lo else 0.0
    return int(np.clip(np.round(x * (len(speeds) - 1)), 0, len(speeds) - 1))


def predict_plan(
    scene: Scene, action: ActionName, then: ActionName | None = None, horizon: float = HORIZON
) -> Plan:
    """Ego motion if ``action`` is taken now and ``then`` (default: the same) at later steps."""
    then = then or action
    e = scene.ego
    speeds = e.target_speeds or [e.target_speed]
    target = e.target_speed
    v, s = e.speed, 0.0
    n = round(horizon / DT) + 1
    ts, ss, vs = np.empty(n), np.empty(n), np.empty(n)
    for k in range(n):
        t = k * DT
        act = action if k == 0 else then
        if (
            act in ("speed_up", "slow_down")
            and abs(t / DECISION_PERIOD - round(t / DECISION_PERIOD)) < 1e-6
        ):
            idx = _speed_index(v, speeds) + (1 if act == "speed_up" else -1)
            target = speeds[int(np.clip(idx, 0, len(speeds) - 1))]
        ts[k], ss[k], vs[k] = t, s, v
        a = (target - v) / TAU_ACC
        v_next = max(v + a * DT, 0.0)
        s += 0.5 * (v + v_next) * DT
        v = v_next
    return Plan(action, ts, ss, vs)


def _time_at(plan: Plan, distance: float) -> float:
    """First time the ego vehicle has travelled ``distance``; inf if not within the horizon."""
    if distance <= 0:
        return 0.0
    idx = int(np.searchsorted(plan.s, distance))
    return float(plan.t[idx]) if idx < plan.t.size else math.inf


def _other_interval(
    c: Conflict, speed: float, length: float, p: RuleParams = DEFAULT_PARAMS
) -> tuple[float, float]:
    enter_d = c.other_distance - length
    exit_d = c.other_distance + p.zone_m + length
    if speed < 0.5:
        # A stopped vehicle (yielding, queued) may start again at any time: assume it pulls
        # away at start_acc from now on.
        return (
            math.sqrt(2.0 * max(enter_d, 0.0) / p.start_acc),
            math.sqrt(2.0 * max(exit_d, 0.0) / p.start_acc),
        )
    return max(enter_d, 0.0) / speed, max(exit_d, 0.0) / speed


def _crossing_violation(
    plan: Plan, c: Conflict, speed: float, length: float, p: RuleParams = DEFAULT_PARAMS
) -> float:
    if speed <= p.yield_speed and c.other_distance <= YIELD_REACH:
        return 0.0  # waiting at its conflict point: it yields (a lesson from timeouts)
    o_in, o_out = _other_interval(c, speed, length, p)
    if math.isinf(o_in):
        return 0.0
    e_in = _time_at(plan, c.ego_distance - length)
    e_out = _time_at(plan, c.ego_distance + p.zone_m + length)
    if math.isinf(e_in):
        # Never reaches the zone within the horizon: safe only if it could still stop.
        stop_margin = c.ego_distance - length - plan.s[-1] - plan.v[-1] ** 2 / (2 * 5.0)
        return 0.0 if stop_margin > 0 or plan.v[-1] < 0.5 else 0.3
    overlap = min(e_out, o_out + p.buffer_s) - max(e_in, o_in - p.buffer_s)
    if p.min_enter_ttcp_s > 0 and e_in < o_in and o_in < p.min_enter_ttcp_s:
        # Entering first ahead of a vehicle this close in time: a constraint from reflection.
        overlap = max(overlap, p.min_enter_ttcp_s - o_in)
    return max(overlap, 0.0)


def _following_violation(
    plan: Plan, gap0: float, leader_speed: float, p: RuleParams = DEFAULT_PARAMS
) -> float:
    gap = gap0 + leader_speed * plan.t - plan.s
    need = p.min_gap_m + p.headway_s * np.maximum(plan.v - leader_speed, 0.0) + 0.3 * plan.v
    # A leader braking hard is beyond one policy step; require the gap to stay stoppable.
    missing = need - gap
    return float(max(missing.max(), 0.0) / 5.0)


def _behind_violation(plan: Plan, gap0: float, follower_speed: float) -> float:
    # The follower reacts within about a second; check that window only.
    w = plan.t <= 1.5
    gap = gap0 + plan.s[w] - follower_speed * plan.t[w]
    return float(max((1.0 - gap).max(), 0.0) / 5.0)


def assess(scene: Scene, action: ActionName, p: RuleParams = DEFAULT_PARAMS) -> Assessment:
    """Safety of ``action``: kept up (the long-term consequence) or followed by braking.

    An action is safe when either continuation is: a vehicle that can still stop before a
    conflict zone may approach it.
    """
    keep = _assess_plan(scene, predict_plan(scene, action), p)
    if keep.violation == 0 or action == "slow_down":
        return keep
    plan = predict_plan(scene, action, then="slow_down")
    junction = scene.ego.distance_to_junction
    if junction is not None and plan.s[-1] > junction + p.commit_margin_m:
        return keep  # braking would stop inside the junction, in everybody's way
    brake = _assess_plan(scene, plan, p)
    return brake if brake.violation < keep.violation else keep


def _assess_plan(scene: Scene, plan: Plan, p: RuleParams = DEFAULT_PARAMS) -> Assessment:
    action = plan.action
    worst, worst_v = "no conflict", 0.0
    kind: str | None = None
    speed: float | None = None
    for veh in scene.vehicles:
        c = veh.conflict
        if c is None:
            continue
        if c.kind == "crossing":
            v = _crossing_violation(plan, c, veh.speed, veh.length, p)
        elif c.kind == "following":
            v = _following_violation(plan, c.ego_distance, veh.speed, p)
        else:
            v = _behind_violation(plan, c.other_distance, veh.speed)
        if v > worst_v:
            worst_v, worst = v, f"vehicle {veh.id} ({c.kind}, TTCP {_fmt(c.ttcp)})"
            kind, speed = c.kind, veh.speed
    return Assessment(action, worst_v, worst, float(plan.s[-1]), kind, speed)


def _fmt(x: float | None) -> str:
    return "never" if x is None else f"{x:.1f} s"


def _gap(scene: Scene, relation: str) -> LaneGap | None:
    return next((g for g in scene.gaps if g.relation == relation), None)


def lane_change_safe(
    scene: Scene, gap: LaneGap, p: RuleParams = DEFAULT_PARAMS
) -> tuple[bool, str]:
    v = scene.ego.speed
    # Running out of acceleration lane: a tighter gap beats the barrier.
    end = scene.ego.distance_to_lane_end
    k = (0.5 if end is not None and end < 25.0 else 1.0) * p.gap_accept
    ahead_ok = gap.gap_ahead is None or gap.gap_ahead > k * (
        6.0 + 0.8 * max(v - (gap.speed_ahead or 0.0), 0.0) + 0.3 * v
    )
    behind_ok = gap.gap_behind is None or gap.gap_behind > k * (
        6.0 + 1.5 * max((gap.speed_behind or 0.0) - v, 0.0) + 0.2 * v
    )
    why = (
        f"lane {gap.lane}: ahead {'ok' if ahead_ok else 'too close'}, "
        f"behind {'ok' if behind_ok else 'too close'}"
    )
    return ahead_ok and behind_ok, why


class RuleTeacher:
    """Deterministic expert over the Scene; fast enough to label every training state."""

    name = "rule"

    def __init__(
        self,
        temperature: float = 0.5,
        params: RuleParams = DEFAULT_PARAMS,
        memory: SceneMemory | None = None,
        memory_similarity: float = MEMORY_SIMILARITY,
        lessons: Sequence[str] = (),
    ) -> None:
        """``params``: the constraints the rules read (``ParamLesson`` sets them); ``memory``:
        past scenes to learn from (``MemoryStore`` in-process, ``MemoryClient`` remote);
        ``lessons``: the texts of the lessons behind ``params``, quoted when they decide."""
        self.temperature = temperature
        self.params = params
        self.memory = memory
        self.memory_similarity = memory_similarity
        self.lessons = tuple(lessons)
        #: Memory searches that failed (the advice was then given without memory).
        self.memory_errors = 0

    def advise(self, scenes: list[Scene]) -> list[Advice]:
        return [self.advise_one(s) for s in scenes]

    def advise_one(self, scene: Scene, recalled: Sequence[SearchHit] | None = None) -> Advice:
        """``recalled``: similar past scenes already looked up (the teacher service searches its
        memory service asynchronously); otherwise ``memory`` is searched, when there is one."""
        t0 = time.perf_counter()
        scored = self._score(scene)
        if recalled is not None:
            self._learn(scored, recalled)
        elif self.memory is not None:
            self._recall(scene, scored)
        scores, notes = scored.scores, scored.notes
        available = [a for a in ACTIONS if a in scene.available_actions and a in scores]
        if not available:
            # None of the maneuvers the rules assess is offered (say, only a lane change into a
            # lane the scene has no gap for): take an offered one, and say why.
            only = next(a for a in FALLBACK_ORDER if a in scene.available_actions)
            scores, available = {only: 0.0}, [only]
            notes = {
                only: f"{only}: the only choice left; the rules assess none of the available "
                f"actions ({', '.join(scene.available_actions)}): no gap is known for the "
                "lane change, so it is taken unassessed"
            }
            scored = _Scored(scores, notes, {only: "the only action offered that can be taken"}, {})
        if not all(math.isfinite(scores[a]) for a in available):
            raise UnadvisableScene("the scene's numbers overflow the rule teacher's prediction")
        best = max(available, key=lambda a: scores[a])
        probs = self._probabilities(scores, available, best)
        reasoning = self._reasoning(scene, scored, available, best)
        return Advice(
            action=best,
            probabilities=probs,
            reasoning=reasoning,
            source="rule",
            latency_ms=(time.perf_counter() - t0) * 1000.0,
            prompt_version=None,
        )

    # -- scoring -------------------------------------------------------------------------

    def _score(self, scene: Scene) -> _Scored:
        notes: dict[str, str] = {}
        scores: dict[ActionName, float] = {}
        assessments = {
            a: assess(scene, a, self.params)
            for a in LONGITUDINAL
            if a in scene.available_actions or a == "cruise"
        }
        preference, why = self._preference(scene)
        committed = self._committed(scene)
        for a, asm in assessments.items():
            scores[a] = preference.get(a, 0.0) - 20.0 * asm.violation
            if committed and a != "speed_up":
                scores[a] -= 30.0 if a == "slow_down" else 10.0
            notes[a] = (
                f"{a}: safe, travels {asm.progress:.0f} m in {HORIZON:.0f} s"
                if asm.violation == 0
                else f"{a}: conflict with {asm.worst} (missing separation {asm.violation:.2f})"
            )
        self._lane_changes(scene, scores, notes, assessments)
        rules: dict[str, str] = {a: why for a in assessments}
        if committed:
            rules["speed_up"] = (
                "commitment: inside the junction or too fast to stop before it, so clear it "
                "rather than stop in it"
            )
        return _Scored(scores, notes, rules, preference)

    def _committed(self, scene: Scene) -> bool:
        """Inside the junction, or too fast to stop before it: clear it, never stop in it."""
        d = scene.ego.distance_to_junction
        if d is None or "speed_up" not in scene.available_actions:
            return False
        braking = predict_plan(scene, "slow_down").s[-1]
        return d <= 0.0 or braking > d + self.params.commit_margin_m

    def _preference(self, scene: Scene) -> tuple[dict[ActionName, float], str]:
        """How much each longitudinal action is wanted, before safety, and the rule why."""
        e = scene.ego
        top = max(e.target_speeds) if e.target_speeds else e.target_speed
        pref: dict[ActionName, float] = {"speed_up": 1.0, "cruise": 0.6, "slow_down": 0.0}
        why = "progress: the faster maneuver is preferred when it is safe"
        if scene.scenario == "merge" and not e.on_main_road:
            pref, why = self._merge_speed_preference(scene)
        elif e.speed >= top - 0.5:
            pref["speed_up"] = 0.6  # nothing to gain
            why = "progress: already at top speed, so cruising keeps it"
        excess = self._cut_in_excess(scene)
        if excess > 3.0:
            pref["speed_up"] = min(pref["speed_up"], 0.2)
            why = (
                f"cut-in risk: the ego vehicle is {excess:.0f} m/s faster than a vehicle close "
                "by in the next lane, so it does not speed up past it"
            )
        if excess > 8.0:
            pref["cruise"] = min(pref["cruise"], 0.3)
            pref["slow_down"] = max(pref["slow_down"], 0.6)
            why = (
                f"cut-in risk: the ego vehicle is {excess:.0f} m/s faster than a vehicle close "
                "by in the next lane, so it slows down"
            )
        return pref, why

    @staticmethod
    def _cut_in_excess(scene: Scene) -> float:
        """How much faster [m/s] the ego is than the nearest slower leader in a next lane."""
        v = scene.ego.speed
        return max(
            (
                v - (g.speed_ahead or 0.0)
                for g in scene.gaps
                if g.relation in ("left", "right")
                and g.gap_ahead is not None
                and g.gap_ahead < (25.0 if v - (g.speed_ahead or 0.0) > 8.0 else 40.0)
            ),
            default=0.0,
        )

    def _merge_speed_preference(self, scene: Scene) -> tuple[dict[ActionName, float], str]:
        """On the ramp: match the speed of main-road lane 1 and slot in beside a gap."""
        e = scene.ego
        left = _gap(scene, "left")
        faster: dict[ActionName, float] = {"speed_up": 1.0, "cruise": 0.6, "slow_down": 0.0}
        slower: dict[ActionName, float] = {"slow_down": 1.0, "cruise": 0.6, "speed_up": 0.0}
        hold: dict[ActionName, float] = {"cruise": 1.0, "speed_up": 0.5, "slow_down": 0.5}
        if left is None:
            return faster, "on the ramp with no main-road lane beside: gain speed"
        v = e.speed
        if left.gap_behind is not None and left.gap_behind < 10.0 and (left.speed_behind or 0) > v:
            return slower, (
                f"on the ramp, a faster vehicle {left.gap_behind:.0f} m behind in lane "
                f"{left.lane} is about to be alongside: let it pass"
            )
        if (
            left.gap_ahead is not None
            and left.gap_ahead < 10.0
            and (left.speed_ahead or 0) <= v + 2
        ):
            return slower, (
                f"on the ramp, a vehicle {left.gap_ahead:.0f} m ahead in lane {left.lane} "
                "is no faster than the ego vehicle: drop behind it to merge"
            )
        # Match the traffic we will merge into: the leader in lane 1 even far ahead (it sets
        # the speed of the gap behind it), a follower only when close.
        near = [
            (g, sp)
            for g, sp, reach in (
                (left.gap_ahead, left.speed_ahead, 150.0),
                (left.gap_behind, left.speed_behind, 60.0),
            )
            if g is not None and sp is not None and g < reach
        ]
        if not near:
            return faster, f"on the ramp, lane {left.lane} is free nearby: gain speed"
        v_ref = min(near)[1]
        if v > v_ref + 3.0:
            return slower, f"on the ramp: match lane {left.lane}'s {v_ref:.0f} m/s (slower)"
        if v < v_ref - 3.0:
            return faster, f"on the ramp: match lane {left.lane}'s {v_ref:.0f} m/s (faster)"
        return hold, f"on the ramp: already at lane {left.lane}'s {v_ref:.0f} m/s, hold it"

    def _lane_changes(
        self,
        scene: Scene,
        scores: dict[ActionName, float],
        notes: dict[str, str],
        assessments: dict[ActionName, Assessment],
    ) -> None:
        e = scene.ego
        current = _gap(scene, "current")
        cruise = assessments["cruise"]
        for action, relation in (("turn_left", "left"), ("turn_right", "right")):
            if action not in scene.available_actions:
                continue
            gap = _gap(scene, relation)
            if gap is None:
                continue
            safe, why = lane_change_safe(scene, gap, self.params)
            if not safe:
                scores[action] = -50.0
                notes[action] = f"{action}: unsafe, {why}"
                continue
            # Long-term: the new lane's leader and follower, at the current speed or braking.
            target_violation = self._target_lane_violation(scene, gap)
            if target_violation > 0:
                scores[action] = -20.0 * target_violation
                notes[action] = (
                    f"{action}: {why}, but the gap in lane {gap.lane} would close "
                    f"(missing separation {target_violation:.2f})"
                )
                continue
            if scene.scenario == "merge" and not e.on_main_road and action == "turn_left":
                scores[action] = 3.0  # merging is the task
                notes[action] = f"{action}: merge now, {why}"
                continue
            gain = self._lane_gain(current, gap, e.speed)
            blocked = cruise.violation > 0 or (
                current is not None
                and current.gap_ahead is not None
                and current.gap_ahead < 25.0 + e.speed
                and (current.speed_ahead or 0) < e.target_speed - 1
            )
            if blocked and gain > 0:
                scores[action] = 1.2 + 0.01 * gain
                notes[action] = f"{action}: current lane blocked, {why}, {gain:.0f} m more room"
            else:
                bias = 0.05 if action == "turn_right" else 0.0  # keep right when free
                scores[action] = 0.5 + bias if gain > 30 else 0.2 + bias
                notes[action] = f"{action}: possible ({why}) but little to gain"

    def _target_lane_violation(self, scene: Scene, gap: LaneGap) -> float:
        best = math.inf
        for then in ("cruise", "slow_down"):
            plan = predict_plan(scene, "cruise", then=then)
            v = 0.0
            if gap.gap_ahead is not None:
                v = max(
                    v,
                    _following_violation(plan, gap.gap_ahead, gap.speed_ahead or 0.0, self.params),
                )
            if gap.gap_behind is not None:
                v = max(v, _behind_violation(plan, gap.gap_behind, gap.speed_behind or 0.0))
            best = min(best, v)
        return best

    @staticmethod
    def _lane_gain(current: LaneGap | None, target: LaneGap, speed: float) -> float:
        free = 200.0

        def room(g: LaneGap | None) -> float:
            if g is None or g.gap_ahead is None:
                return free
            return g.gap_ahead + 3.0 * ((g.speed_ahead or 0) - speed)

        return room(target) - room(current)

    def _probabilities(
        self, scores: dict[ActionName, float], available: list[ActionName], best: ActionName
    ) -> dict[ActionName, float]:
        vals = np.array([scores[a] for a in available]) / self.temperature
        p = np.exp(vals - vals.max())
        p /= p.sum()
        probs: dict[ActionName, float] = {a: 0.0 for a in ACTIONS}
        for a, pa in zip(available, p, strict=True):
            probs[a] = float(pa)
        return probs

    # -- reasoning -----------------------------------------------------------------------

    def _recall(self, scene: Scene, scored: _Scored) -> None:
        """Learn from similar past scenes: never repeat an action that ended badly there; weigh
        the action that reflection corrected it to."""
        assert self.memory is not None
        hits = similar_scenes(self.memory, scene, self.memory_similarity)
        if hits is None:
            self.memory_errors += 1
            return
        self._learn(scored, hits)

    @staticmethod
    def _learn(scored: _Scored, hits: Sequence[SearchHit]) -> None:
        for hit in hits:
            m = hit.memory
            if m.action not in scored.scores or m.action in scored.memory:
                continue  # one memory per action: the most similar
            where = f"memory #{m.id} (similarity {hit.similarity:.3f}"
            where += f", episode {m.episode})" if m.episode is not None else ")"
            if m.source == "hindsight":
                scored.scores[m.action] += HINDSIGHT_BONUS
                scored.memory[m.action] = (
                    f"{where}: replayed in hindsight, {m.action} there still reached the exit"
                )
            elif m.source == "reflection":
                scored.scores[m.action] += CORRECTED_BONUS
                scored.memory[m.action] = f"{where}: reflection corrected it to {m.action}"
            elif m.crashed:
                scored.scores[m.action] -= BAD_PENALTY
                scored.memory[m.action] = f"{where}: {m.action} there ended in a crash"

    def _reasoning(
        self, scene: Scene, scored: _Scored, available: list[ActionName], best: ActionName
    ) -> str:
        scores, notes = scored.scores, scored.notes
        critical = [
            v
            for v in scene.vehicles
            if v.conflict is not None and v.conflict.danger in ("critical", "high")
        ]
        if critical:
            risk = "; ".join(
                f"vehicle {v.id} {v.conflict.kind} conflict, TTCP {_fmt(v.conflict.ttcp)}, "  # type: ignore[union-attr]
                f"delta {_fmt(v.conflict.delta_ttcp)} [{v.conflict.danger}]"  # type: ignore[union-attr]
                for v in critical
            )
        else:
            risk = f"no high-danger conflict (min TTCP {_fmt(scene.tau_min)})"
        ranked = sorted(notes, key=lambda a: -scores.get(a, -99))  # type: ignore[call-overload]
        rule = self._deciding_rule(scored, available, best)
        steps = [
            f"1. Collision severity: {risk}.",
            "2. Consequences of each maneuver: " + " | ".join(notes[a] for a in ranked) + ".",
            "3. Traffic implications: "
            + (
                "yield to vehicles that reach a conflict point first; keep a safe gap."
                if critical
                else f"no conflict to yield to; {rule}."
            ),
        ]
        if scored.memory:
            steps.append("4. Memory of similar scenes: " + "; ".join(scored.memory.values()) + ".")
        changed = self._changed_params()
        if changed:
            steps.append("Constraints from lessons: " + "; ".join(changed) + ".")
        steps.append(f"Decision: {best}, by the rule: {rule}.")
        return "\n".join(steps)

    def _deciding_rule(self, scored: _Scored, available: list[ActionName], best: ActionName) -> str:
        """The rule that picked ``best`` over the runner-up, in words."""
        others = [a for a in available if a != best]
        if not others:
            return scored.rules.get(best, f"{best} is the only action offered")
        pref = scored.preference
        rule = scored.rules.get(best)
        wanted = [a for a in others if a in pref and best in pref and pref[a] > pref[best]]
        if not wanted:
            # best is the most wanted action: the rule that wants it decided, unless memory
            # tipped a close call.
            runner = max(others, key=lambda a: scored.scores[a])
            if best in scored.memory and scored.scores[best] - scored.scores[runner] < (
                CORRECTED_BONUS
            ):
                return f"memory: {scored.memory[best]}"
            return rule if rule is not None else scored.notes.get(best, best)
        # A more wanted action lost: say what ruled it out.
        top = max(wanted, key=lambda a: pref[a])
        if top in scored.memory and scored.memory[top].endswith("crash"):
            return f"memory: {top} is not repeated, {scored.memory[top]}"
        if best == "speed_up" and rule is not None and rule.startswith("commitment"):
            return rule
        return f"safety: {top} is ruled out, {scored.notes.get(top, top)}"

    def _changed_params(self) -> list[str]:
        out = []
        for name in PARAM_NAMES:
            if name in PREDICTIVE_PARAMS:
                continue  # not read by these rules
            value, default = getattr(self.params, name), getattr(DEFAULT_PARAMS, name)
            if value != default:
                out.append(f"{name} = {value:g} (default {default:g})")
        if out and self.lessons:
            out.append("from lessons: " + " / ".join(self.lessons))
        return out
