"""A model-predictive expert: the Scene's vehicles driven forward by a driver model.

The rule teacher (``telldrive.teachers.rule``) predicts every other vehicle at constant speed
and decides with fixed margins. At the intersection that is where it fails: the crossing
traffic yields to each other, queues and pulls away again (highway-env's ``RegulatedRoad``),
and the rule teacher waits for gaps that open or enters gaps that close
(``bench/results/intersection-ceiling.md``, ``bench/results/teacher-probes.md``).

This teacher rebuilds the road from the Scene alone and simulates it:

- the scenario's road network (the same for every episode of a scenario);
- the ego vehicle from ``scene.ego`` (position, heading, speed, speed set-points and route);
- every other vehicle of the Scene as the scenario's driver model (highway-env's IDM with the
  driver profile the Scene names), on the lane the Scene names, routed to the destination the
  Scene names. What the Scene does not carry is assumed: the desired speed is the profile's
  mean (the scenario's traffic mean speed times the profile's factor; an abnormal driver, whose
  profile the Scene does not name, keeps the standard profile at its current speed), and the
  IDM exponent its mean;
- no vehicle enters the road (the traffic to come is unknown).

A decision searches the next ``horizon`` decisions on that model
(``telldrive.teachers.hindsight.search``: ``speed_up`` first, then ``cruise``, then
``slow_down``, with a growing number of decisions that are not ``speed_up``) and takes the first
action of the first plan that gets through without a crash; where none is found within
``nodes`` simulated decisions it slows down. Lane changes are not searched, so on merge and
highway, where the rule teacher's lane logic does the work, this teacher is the rule teacher
(``scenarios`` says where it searches).

Memory (``memory``, as the rule teacher reads it): where a past scene as similar as
``memory_similarity`` (cosine of ``scene_features``) holds an action that ended in a crash,
the search does not take that action first; where hindsight verified an action there (or
reflection corrected the action to it), the search tries that action first. The reasoning
names the memory. ``params.predict_margin_m`` is the margin and ``params.predict_speed_spread``
the doubt about the other drivers' desired speeds (``variants``; ``ParamLesson`` sets either);
the other parameters are the rule teacher's, where it decides.

It needs the scenario's config (its traffic mean speed, simulation frequency and duration):
the Scene does not carry them, so it uses ``env_config`` (the scenario's defaults unless
given). Measured: ``bench/results/predictive-teacher.md``.
"""

from __future__ import annotations

import json
import time
from collections.abc import Sequence
from typing import Any

import numpy as np
from highway_env import utils as hw_utils

from telldrive.driving.actions import action_names
from telldrive.driving.vehicles import PROFILES, ProfiledIDMVehicle
from telldrive.schemas import ACTIONS, ActionName, Advice, Scene, SearchHit
from telldrive.teachers.hindsight import ORDER, Budget, copy_env, search
from telldrive.teachers.params import DEFAULT_PARAMS, RuleParams
from telldrive.teachers.rule import (
    MEMORY_SIMILARITY,
    RuleTeacher,
    SceneMemory,
    UnadvisableScene,
    similar_scenes,
)

#: where it searches by default (elsewhere it is the rule teacher)
SCENARIOS: tuple[str, ...] = ("intersection",)
HORIZON = 5  # decisions searched ahead
NODES = 500  # simulated decisions per advice at most
MAX_SLACK = 8  # decisions other than speed_up in a plan
#: probability left to each action other than the chosen one (``RuleParams.predict_others_p``'s
#: default)
OTHERS_P = DEFAULT_PARAMS.predict_others_p
#: the ego vehicle's margin in the model [m] (``RuleParams.predict_margin_m``'s default):
#: chosen on the intersection's seeds 920000+k (100 episodes: 86% at 0 m, 91% at 1 m, 82% at
#: 2 m; bench/results/predictive-teacher.md)
MARGIN_M = DEFAULT_PARAMS.predict_margin_m


class UnmodelledScene(UnadvisableScene):
    """A Scene the model cannot rebuild (a lane its road network does not have): the teacher
    service answers it with a 422."""


def lane_index(name: str) -> tuple[str, str, int]:
    """``'from>to:id'`` (``'*'``: any lane, taken as 0) as highway-env's lane index."""
    try:
        ends, lane_id = name.rsplit(":", 1)
        start, end = ends.split(">")
        return start, end, 0 if lane_id == "*" else int(lane_id)
    except ValueError as exc:
        raise UnmodelledScene(f"lane {name!r} is not 'from>to:id'") from exc


class PredictiveTeacher:
    """Decides by simulating the Scene forward (module docstring); ``RuleTeacher`` elsewhere."""

    name = "predictive"

    def __init__(
        self,
        horizon: int = HORIZON,
        nodes: int = NODES,
        max_slack: int = MAX_SLACK,
        env_config: dict[str, Any] | None = None,
        scenarios: Sequence[str] = SCENARIOS,
        fallback: RuleTeacher | None = None,
        margin_m: float | None = None,
        params: RuleParams = DEFAULT_PARAMS,
        memory: SceneMemory | None = None,
        memory_similarity: float = MEMORY_SIMILARITY,
    ) -> None:
        """``margin_m``: the ego vehicle is taken this much longer and wider in the model [m],
        so that a plan must pass the other vehicles by that much more (a margin for what the
        model gets wrong about them); default ``params.predict_margin_m``. ``fallback``: the
        teacher where this one does not search (default: the rule teacher with ``params`` and
        ``memory``). ``memory``: past scenes to learn from (module docstring)."""
        if horizon < 1 or nodes < 1 or max_slack < 0:
            raise ValueError("horizon and nodes must be >= 1, max_slack >= 0")
        margin_m = params.predict_margin_m if margin_m is None else margin_m
        if not 0.0 <= margin_m <= 10.0:
            raise ValueError(f"margin_m must be in [0, 10] m, got {margin_m}")
        self.margin_m = margin_m
        self.params = params
        self.memory = memory
        self.memory_similarity = memory_similarity
        #: Memory searches that failed (the advice was then given without memory).
        self.memory_errors = 0
        self.horizon = horizon
        self.nodes = nodes
        self.max_slack = max_slack
        self.env_config = dict(env_config or {})
        self.scenarios = tuple(scenarios)
        self.fallback = fallback or RuleTeacher(params=params, memory=memory)
        self._templates: dict[str, Any] = {}
        #: simulated decisions over all advice so far
        self.nodes_used = 0

    def advise(self, scenes: list[Scene]) -> list[Advice]:
        return [self.advise_one(s) for s in scenes]

    def advise_one(self, scene: Scene, recalled: Sequence[SearchHit] | None = None) -> Advice:
        """``recalled``: similar past scenes already looked up (the teacher service searches
        its memory service asynchronously); otherwise ``memory`` is searched, when there is
        one."""
        if scene.scenario not in self.scenarios:
            return self.fallback.advise_one(scene, recalled=recalled)
        t0 = time.perf_counter()
        model = self.model(scene)
        names = action_names(model)
        avoid, prefer, notes = self._recall(scene, recalled)
        root = None
        if avoid or prefer:
            # at the top (lowest) set-point speed_up (slow_down) keeps it, as cruise does
            def taken(a: ActionName) -> ActionName:
                return a if a in scene.available_actions else "cruise"

            first = [prefer] if prefer is not None else []
            first += [a for a in ORDER if a in names and taken(a) not in avoid and a not in first]
            root = [names.index(a) for a in first] or None
        budget = Budget(self.nodes)
        spread = self.params.predict_speed_spread
        models = [model, *self.variants(model, spread)] if spread else model
        plan = search(models, budget, self.max_slack, horizon=self.horizon, root=root)
        self.nodes_used += budget.used
        n = len(scene.vehicles)
        profiles = "their driver profiles"
        if spread:
            profiles += (
                f", their desired speeds as assumed and {spread:g} m/s above and below "
                "(a plan must get through all three)"
            )
        if plan:
            searched: ActionName = names[plan[0]]
            steps = ", ".join(names[a] for a in plan)
            found = (
                f"Simulated the {n} vehicles of the scene forward with {profiles} "
                f"({budget.used} simulated decisions): the plan {steps} gets through the next "
                f"{len(plan)} s without a collision, with the fewest decisions that are not "
                "speed_up. Rule: take the first action of the fastest plan that the simulation "
                "finds free of collisions"
            )
        else:
            searched = "slow_down"
            found = (
                f"Simulated the {n} vehicles of the scene forward with {profiles} "
                f"({budget.used} simulated decisions): no plan within the search gets through "
                f"the next {self.horizon} s without a collision. Rule: when no plan is safe, "
                "lose speed"
            )
        action = searched
        if action not in scene.available_actions:
            # speed_up at the top set-point or slow_down at the lowest keeps the set-point:
            # cruise does the same
            action = "cruise" if "cruise" in scene.available_actions else scene.available_actions[0]
            found += f" ({searched} is not offered here; {action} keeps the set-point)"
        if notes:
            found += ". Memory of similar scenes: " + "; ".join(notes)
        reasoning = f"{found}; so {action}."
        others = [a for a in ACTIONS if a in scene.available_actions and a != action]
        probs = {a: 0.0 for a in ACTIONS}
        for a in others:
            probs[a] = self.params.predict_others_p
        probs[action] = 1.0 - self.params.predict_others_p * len(others)
        return Advice(
            action=action,
            probabilities=probs,
            reasoning=reasoning,
            source="predictive",
            latency_ms=(time.perf_counter() - t0) * 1000.0,
            prompt_version=None,
        )

    def _recall(
        self, scene: Scene, recalled: Sequence[SearchHit] | None = None
    ) -> tuple[list[ActionName], ActionName | None, list[str]]:
        """From similar past scenes (``recalled``, or else searched in ``memory``): the actions
        not to take first (they ended in a crash there), the action to try first (verified in
        hindsight, or else corrected by reflection), and what the reasoning says of them."""
        if recalled is not None:
            hits: Sequence[SearchHit] | None = recalled
        elif self.memory is None:
            return [], None, []
        else:
            hits = similar_scenes(self.memory, scene, self.memory_similarity)
        if hits is None:
            self.memory_errors += 1
            return [], None, []
        avoid: list[ActionName] = []
        verified: dict[str, tuple[ActionName, str]] = {}
        notes: list[str] = []
        for hit in hits:  # most similar first
            m = hit.memory
            where = f"memory #{m.id} (similarity {hit.similarity:.3f}"
            where += f", episode {m.episode})" if m.episode is not None else ")"
            if m.source in ("hindsight", "reflection"):
                if m.source not in verified and m.action not in avoid:
                    how = "replayed in hindsight, " if m.source == "hindsight" else "reflection "
                    how += "still reached the exit" if m.source == "hindsight" else "corrected"
                    verified[m.source] = (m.action, f"{where}: {how} with {m.action}")
            elif m.crashed and m.action not in avoid and m.action in ORDER:
                avoid.append(m.action)
                notes.append(f"{where}: {m.action} there ended in a crash, not taken first")
        pick = verified.get("hindsight") or verified.get("reflection")
        prefer = None
        if pick is not None and pick[0] not in avoid and pick[0] in ORDER:
            prefer = pick[0]
            notes.insert(0, f"{pick[1]}, tried first")
        return avoid, prefer, notes

    # -- the model -----------------------------------------------------------------------

    def _template(self, scenario: str) -> Any:
        """A reset env of the scenario with no traffic to come, its road to be replaced: the
        batched simulator where it applies (the config's ``simulation``; the fast path where
        the batched simulator does not reproduce the config), whose trajectories equal
        stock highway-env's."""
        if scenario not in self._templates:
            from telldrive.driving import make_env
            from telldrive.driving.batched import BatchedUnsupported

            config = {**self.env_config, "spawn_probability": 0.0, "ego_state": False}
            asked = config.get("simulation", "batched")
            config["simulation"] = "fast" if asked == "stock" else asked  # the same trajectories
            env = make_env(scenario, config)
            env.reset(seed=0)
            try:
                copy_env(env.unwrapped).step(0)
            except BatchedUnsupported:
                # a config that the batched simulator does not reproduce: the fast path
                env = make_env(scenario, {**config, "simulation": "fast"})
                env.reset(seed=0)
            self._templates[scenario] = env.unwrapped
        return self._templates[scenario]

    def model(self, scene: Scene) -> Any:
        """An unwrapped env whose road holds the Scene's vehicles (module docstring)."""
        base = copy_env(self._template(scene.scenario))
        road = base.road
        net = road.network
        config = base.config
        e = scene.ego
        route = [lane_index(r) for r in e.route] or [lane_index(e.lane)]
        for idx in route:
            self._check_lane(net, idx)
        ego_cls = base.action_type.vehicle_class
        ego = ego_cls(
            road,
            np.array([e.x, e.y], dtype=float),
            heading=e.heading,
            speed=e.speed,
            target_lane_index=route[0],
        )
        ego.lane_index = self._check_lane(net, lane_index(e.lane))
        ego.lane = net.get_lane(ego.lane_index)
        ego.route = route
        ego.target_speeds = np.array(e.target_speeds or [e.target_speed], dtype=float)
        ego.speed_index = ego.speed_to_index(e.target_speed)
        ego.target_speed = e.target_speed
        if self.margin_m > 0:
            ego.LENGTH = ego.LENGTH + self.margin_m
            ego.WIDTH = ego.WIDTH + self.margin_m
            ego.diagonal = float(np.hypot(ego.LENGTH, ego.WIDTH))
        other_cls = hw_utils.class_from_path(config["other_vehicles_type"])
        traffic = getattr(road, "traffic", None)
        base_distance = next(
            k.__dict__["DISTANCE_WANTED"]
            for k in other_cls.__mro__
            if "DISTANCE_WANTED" in k.__dict__
        )
        others: list[tuple[int, Any]] = []
        for s in scene.vehicles:
            idx = self._check_lane(net, lane_index(s.lane))
            v = other_cls(
                road,
                np.array([s.x, s.y], dtype=float),
                heading=s.heading,
                speed=s.speed,
                target_lane_index=idx,
            )
            v.lane_index, v.lane = idx, net.get_lane(idx)
            if s.destination is not None and s.destination in net.graph:
                v.plan_route_to(s.destination)
            abnormal = s.profile not in PROFILES
            p = PROFILES["standard" if abnormal else s.profile]
            if isinstance(v, ProfiledIDMVehicle):
                v.profile, v.abnormal = p.name, abnormal
            v.TIME_WANTED, v.DISTANCE_WANTED = p.time_wanted, base_distance + p.distance_offset
            v.COMFORT_ACC_MAX, v.COMFORT_ACC_MIN = p.comfort_acc_max, p.comfort_acc_min
            v.POLITENESS = p.politeness
            if abnormal or traffic is None:
                v.target_speed = max(float(s.speed), 1.0)
            else:
                v.target_speed = max(traffic.mean_speed * p.speed_factor, 1.0)
            v.LENGTH = s.length
            others.append((s.id, v))
        # The road's order (the Scene's ids); the ego vehicle where the ids leave a gap.
        others.sort(key=lambda item: item[0])
        ids = [i for i, _ in others]
        ego_at = next((k for k, i in enumerate(ids) if i != k), len(ids))
        vehicles = [v for _, v in others]
        vehicles.insert(ego_at, ego)
        road.vehicles = vehicles
        base.controlled_vehicles = [ego]
        base.time = float(scene.time)
        base.steps = round(scene.time * config["simulation_frequency"])
        if hasattr(road, "steps"):
            # RegulatedRoad checks its rules every few steps, counted from the reset's warm-up
            road.steps = round((scene.time + 3.0) * config["simulation_frequency"])
        return base

    @staticmethod
    def variants(model: Any, spread: float) -> list[Any]:
        """Two copies of ``model``, every other driver's desired speed ``spread`` higher in the
        first and ``spread`` lower in the second (at least 1 m/s), the abnormal drivers'
        included (their desired speed is a guess too): what a doubt of ``spread`` also checks."""
        out = []
        for delta in (spread, -spread):
            other = copy_env(model)
            ego = other.controlled_vehicles[0]
            for v in other.road.vehicles:
                if v is not ego:
                    v.target_speed = max(float(v.target_speed) + delta, 1.0)
            out.append(other)
        return out

    @staticmethod
    def _check_lane(net: Any, idx: tuple[str, str, int]) -> tuple[str, str, int]:
        start, end, lane_id = idx
        lanes = net.graph.get(start, {}).get(end)
        if not lanes:
            raise UnmodelledScene(f"the road has no lane {start}>{end}")
        return start, end, min(lane_id, len(lanes) - 1)


class PredictiveByConfig:
    """Predictive teachers keyed by the config of the env they advise in: the Scene does not
    carry the traffic's mean speed or the episode's duration, so an evaluation that drives
    several configs (the test traffic and the held-out traffic) gets the model of each."""

    def __init__(self, **kwargs: Any) -> None:
        self.kwargs = kwargs
        self.teachers: dict[str, PredictiveTeacher] = {}

    def for_env(self, env: Any) -> PredictiveTeacher:
        config = dict(env.unwrapped.config)
        key = json.dumps(config, sort_keys=True, default=str)
        if key not in self.teachers:
            self.teachers[key] = PredictiveTeacher(env_config=config, **self.kwargs)
        return self.teachers[key]

    def chooser(self) -> Any:
        """An evaluation chooser (``telldrive.evaluation.Chooser``) that drives with it."""
        from telldrive.driving import action_index

        def choose(env: Any, scene: Scene, obs: Any) -> int:
            return action_index(env, self.for_env(env).advise_one(scene).action)

        return choose
