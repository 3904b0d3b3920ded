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

import math
import time
from dataclasses import dataclass

import numpy as np

from telldrive.schemas import ACTIONS, ActionName, Advice, Conflict, LaneGap, Scene

TAU_ACC = 0.6  # [s] highway-env ControlledVehicle speed controller time constant
DT = 0.1  # [s] prediction step
HORIZON = 6.0  # [s]
DECISION_PERIOD = 1.0  # [s] one policy step
BUFFER = 0.3  # [s] required separation of conflict-zone occupancy
ZONE = 4.0  # [m] length of a conflict zone along a path, beyond the first contact
MIN_GAP = 2.5  # [m]
HEADWAY = 0.5  # [s] extra gap per m/s of ego speed, following
START_ACC = 2.0  # [m/s2] assumed start-up acceleration of a stopped vehicle
LONGITUDINAL: tuple[ActionName, ...] = ("speed_up", "cruise", "slow_down")
#: The action taken when the rules assess none of the available ones: the least committing first.
FALLBACK_ORDER: tuple[ActionName, ...] = (
    "cruise",
    "slow_down",
    "speed_up",
    "turn_right",
    "turn_left",
)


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


def _other_interval(c: Conflict, speed: float, length: float) -> tuple[float, float]:
    enter_d = c.other_distance - length
    exit_d = c.other_distance + ZONE + length
    if speed < 0.5:
        # A stopped vehicle (yielding, queued) may start again at any time: assume it pulls
        # away at START_ACC from now on.
        return (
            math.sqrt(2.0 * max(enter_d, 0.0) / START_ACC),
            math.sqrt(2.0 * max(exit_d, 0.0) / START_ACC),
        )
    return max(enter_d, 0.0) / speed, max(exit_d, 0.0) / speed


def _crossing_violation(plan: Plan, c: Conflict, speed: float, length: float) -> float:
    o_in, o_out = _other_interval(c, speed, length)
    if math.isinf(o_in):
        return 0.0
    e_in = _time_at(plan, c.ego_distance - length)
    e_out = _time_at(plan, c.ego_distance + ZONE + length)
    if math.isinf(e_in):
        # Never reaches the zone within the horizon: safe only if it could still stop.
        stop_margin = c.ego_distance - length - plan.s[-1] - plan.v[-1] ** 2 / (2 * 5.0)
        return 0.0 if stop_margin > 0 or plan.v[-1] < 0.5 else 0.3
    overlap = min(e_out, o_out + BUFFER) - max(e_in, o_in - BUFFER)
    return max(overlap, 0.0)


def _following_violation(plan: Plan, gap0: float, leader_speed: float) -> float:
    gap = gap0 + leader_speed * plan.t - plan.s
    need = MIN_GAP + HEADWAY * np.maximum(plan.v - leader_speed, 0.0) + 0.3 * plan.v
    # A leader braking hard is beyond one policy step; require the gap to stay stoppable.
    missing = need - gap
    return float(max(missing.max(), 0.0) / 5.0)


def _behind_violation(plan: Plan, gap0: float, follower_speed: float) -> float:
    # The follower reacts within about a second; check that window only.
    w = plan.t <= 1.5
    gap = gap0 + plan.s[w] - follower_speed * plan.t[w]
    return float(max((1.0 - gap).max(), 0.0) / 5.0)


def assess(scene: Scene, action: ActionName) -> Assessment:
    """Safety of ``action``: kept up (the long-term consequence) or followed by braking.

    An action is safe when either continuation is: a vehicle that can still stop before a
    conflict zone may approach it.
    """
    keep = _assess_plan(scene, predict_plan(scene, action))
    if keep.violation == 0 or action == "slow_down":
        return keep
    plan = predict_plan(scene, action, then="slow_down")
    junction = scene.ego.distance_to_junction
    if junction is not None and plan.s[-1] > junction + 0.5:
        return keep  # braking would stop inside the junction, in everybody's way
    brake = _assess_plan(scene, plan)
    return brake if brake.violation < keep.violation else keep


def _assess_plan(scene: Scene, plan: Plan) -> Assessment:
    action = plan.action
    worst, worst_v = "no conflict", 0.0
    for veh in scene.vehicles:
        c = veh.conflict
        if c is None:
            continue
        if c.kind == "crossing":
            v = _crossing_violation(plan, c, veh.speed, veh.length)
        elif c.kind == "following":
            v = _following_violation(plan, c.ego_distance, veh.speed)
        else:
            v = _behind_violation(plan, c.other_distance, veh.speed)
        if v > worst_v:
            worst_v, worst = v, f"vehicle {veh.id} ({c.kind}, TTCP {_fmt(c.ttcp)})"
    return Assessment(action, worst_v, worst, float(plan.s[-1]))


def _fmt(x: float | None) -> str:
    return "never" if x is None else f"{x:.1f} s"


def _gap(scene: Scene, relation: str) -> LaneGap | None:
    return next((g for g in scene.gaps if g.relation == relation), None)


def lane_change_safe(scene: Scene, gap: LaneGap) -> tuple[bool, str]:
    v = scene.ego.speed
    # Running out of acceleration lane: a tighter gap beats the barrier.
    end = scene.ego.distance_to_lane_end
    k = 0.5 if end is not None and end < 25.0 else 1.0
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

    def __init__(self, temperature: float = 0.5) -> None:
        self.temperature = temperature

    def advise(self, scenes: list[Scene]) -> list[Advice]:
        return [self.advise_one(s) for s in scenes]

    def advise_one(self, scene: Scene) -> Advice:
        t0 = time.perf_counter()
        scores, notes = self._score(scene)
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
        if not all(math.isfinite(scores[a]) for a in available):
            raise UnadvisableScene("the scene's numbers overflow the rule teacher's prediction")
        best = max(available, key=lambda a: scores[a])
        probs = self._probabilities(scores, available, best)
        reasoning = self._reasoning(scene, scores, notes, best)
        return Advice(
            action=best,
            probabilities=probs,
            reasoning=reasoning,
            source="rule",
            latency_ms=(time.perf_counter() - t0) * 1000.0,
            prompt_version=None,
        )

    # -- scoring -------------------------------------------------------------------------

    def _score(self, scene: Scene) -> tuple[dict[ActionName, float], dict[str, str]]:
        notes: dict[str, str] = {}
        scores: dict[ActionName, float] = {}
        assessments = {
            a: assess(scene, a)
            for a in LONGITUDINAL
            if a in scene.available_actions or a == "cruise"
        }
        preference = self._preference(scene)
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
        return scores, notes

    @staticmethod
    def _committed(scene: Scene) -> bool:
        """Inside the junction, or too fast to stop before it: clear it, never stop in it."""
        d = scene.ego.distance_to_junction
        if d is None or "speed_up" not in scene.available_actions:
            return False
        braking = predict_plan(scene, "slow_down").s[-1]
        return d <= 0.0 or braking > d + 0.5

    def _preference(self, scene: Scene) -> dict[ActionName, float]:
        e = scene.ego
        top = max(e.target_speeds) if e.target_speeds else e.target_speed
        pref: dict[ActionName, float] = {"speed_up": 1.0, "cruise": 0.6, "slow_down": 0.0}
        if scene.scenario == "merge" and not e.on_main_road:
            pref = self._merge_speed_preference(scene)
        elif e.speed >= top - 0.5:
            pref["speed_up"] = 0.6  # nothing to gain
        excess = self._cut_in_excess(scene)
        if excess > 3.0:
            # Passing much slower traffic close by in the next lane invites a cut-in.
            pref["speed_up"] = min(pref["speed_up"], 0.2)
        if excess > 8.0:
            pref["cruise"] = min(pref["cruise"], 0.3)
            pref["slow_down"] = max(pref["slow_down"], 0.6)
        return pref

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

    def _merge_speed_preference(self, scene: Scene) -> dict[ActionName, float]:
        """On the ramp: match the speed of main-road lane 1 and slot in beside a gap."""
        e = scene.ego
        left = _gap(scene, "left")
        faster: dict[ActionName, float] = {"speed_up": 1.0, "cruise": 0.6, "slow_down": 0.0}
        slower: dict[ActionName, float] = {"slow_down": 1.0, "cruise": 0.6, "speed_up": 0.0}
        hold: dict[ActionName, float] = {"cruise": 1.0, "speed_up": 0.5, "slow_down": 0.5}
        if left is None:
            return faster
        v = e.speed
        if left.gap_behind is not None and left.gap_behind < 10.0 and (left.speed_behind or 0) > v:
            return slower  # a faster vehicle is about to be alongside: let it pass
        if (
            left.gap_ahead is not None
            and left.gap_ahead < 10.0
            and (left.speed_ahead or 0) <= v + 2
        ):
            return slower  # a vehicle just ahead in lane 1: drop behind it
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
            return faster
        v_ref = min(near)[1]
        if v > v_ref + 3.0:
            return slower
        if v < v_ref - 3.0:
            return faster
        return hold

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
            safe, why = lane_change_safe(scene, gap)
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

    @staticmethod
    def _target_lane_violation(scene: Scene, gap: LaneGap) -> float:
        best = math.inf
        for then in ("cruise", "slow_down"):
            plan = predict_plan(scene, "cruise", then=then)
            v = 0.0
            if gap.gap_ahead is not None:
                v = max(v, _following_violation(plan, gap.gap_ahead, gap.speed_ahead or 0.0))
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

    def _reasoning(
        self, scene: Scene, scores: dict[ActionName, float], notes: dict[str, str], best: ActionName
    ) -> str:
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
        steps = [
            f"1. Collision severity: {risk}.",
            "2. Consequences of each maneuver: " + " | ".join(notes[a] for a in ranked) + ".",
            "3. Traffic implications: "
            + (
                "yield to vehicles that reach a conflict point first; keep a safe gap."
                if critical
                else "the road is clear enough to keep progressing towards the goal."
            ),
            f"Decision: {best}.",
        ]
        return "\n".join(steps)
