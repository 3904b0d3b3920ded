"""Hindsight: the decision after which a failed episode could no longer succeed, found by replay.

The simulation is deterministic for a seed, a config and a sequence of actions, so an episode
that crashed or timed out can be replayed after the fact, and a copy of it at any step
foretells exactly what each action leads to (the traffic to come included: this is reflection,
after the episode, never advice during one).

``search`` looks for a sequence of actions that arrives without a crash before the time limit:
depth first, ``speed_up`` first, then ``cruise``, then ``slow_down`` (lane changes left out),
with a growing number of decisions other than ``speed_up`` (limited-discrepancy search), within
a budget of simulated decisions.

``point_of_no_return`` replays a failed episode and finds its decisive step: the last step
from which the search still finds an arrival, scanning back from the end (once the exit is out
of reach it stays so, since a plan from a later state extends the actions taken before it; and
the last steps' searches are the smallest). The action that the plan takes there is the
verified correction: reflection's Delta Policy. With a bounded search the step found is the
latest one the search proves, so the true point of no return is at it or later.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from telldrive.schemas import ActionName

ORDER: tuple[ActionName, ...] = ("speed_up", "cruise", "slow_down")


@dataclass
class Budget:
    """Simulated decisions left to a search (shared by the searches of one reflection)."""

    nodes: int
    used: int = 0

    @property
    def left(self) -> bool:
        return self.used < self.nodes


def copy_env(env: Any) -> Any:
    """A deep copy of an unwrapped env for a search node, sharing what a step never changes.

    Shared, not copied: the road network and its lanes (a vehicle's ``lane`` points into it),
    the env's spec and spaces. Dropped: the batched simulator's per-road cache of the object
    rows, which is keyed by the objects' ids and so never holds for a copy (it is rebuilt at
    the copy's first step). The copy steps exactly as a full ``copy.deepcopy`` does; it takes
    about half the time (``bench/results/predictive-teacher.md``)."""
    road = env.road
    net = road.network
    memo: dict[int, Any] = {id(net): net}
    for lane in net.lanes_list():
        memo[id(lane)] = lane
    for name in ("spec", "action_space", "observation_space"):
        value = env.__dict__.get(name)
        if value is not None:
            memo[id(value)] = value
    rows = road.__dict__.get("_batched_static")
    if rows is not None:
        memo[id(rows)] = None
    return copy.deepcopy(env, memo)


def _order(env: Any) -> list[int]:
    from telldrive.driving.actions import action_names

    names = action_names(env)
    return [names.index(n) for n in ORDER if n in names]


def _solve(
    envs: list[Any],
    order: list[int],
    slack: int,
    budget: Budget,
    horizon: int | None,
    depth: int = 0,
    root: list[int] | None = None,
) -> list[int] | None:
    for rank, action in enumerate(root if depth == 0 and root is not None else order):
        if rank > 0 and slack == 0:
            break
        if not budget.left:
            return None
        children, crashed, ended, arrived = [], False, False, True
        for env in envs:
            child = copy_env(env)
            _, _, terminated, truncated, info = child.step(action)
            children.append(child)
            if info.get("crashed"):
                crashed = True
                break
            ended = ended or terminated or truncated
            arrived = arrived and bool(info.get("success"))
        budget.used += 1
        if crashed:
            continue
        if ended:
            if arrived or horizon is not None:
                return [action]
            continue
        if horizon is not None and depth + 1 >= horizon:
            return [action]  # survived the horizon
        rest = _solve(children, order, slack - (rank > 0), budget, horizon, depth + 1)
        if rest is not None:
            return [action, *rest]
    return None


def search(
    env: Any,
    budget: Budget,
    max_slack: int = 8,
    horizon: int | None = None,
    root: Sequence[int] | None = None,
) -> list[int] | None:
    """Action indices that take ``env`` (an unwrapped env, left unchanged) to an arrival without
    a crash; None if none was found with at most ``max_slack`` decisions other than
    ``speed_up`` within the budget. With ``horizon``: a plan that gets through the next
    ``horizon`` decisions (or to the episode's end) without a crash. ``root``: the first
    decision's actions in the order tried (its first costs no slack); default the others'.

    ``env`` may also be a list of envs (variants of one state: a model's alternatives for what
    it does not know): a plan must then get through every one of them (a crash in any is a
    crash; with no horizon, an arrival must arrive in all). A decision counts once against the
    budget however many variants it steps."""
    envs = list(env) if isinstance(env, list | tuple) else [env]
    if not envs:
        raise ValueError("search needs at least one env")
    order = _order(envs[0])
    first = list(root) if root is not None else None
    for slack in range(max_slack + 1):
        plan = _solve(envs, order, slack, budget, horizon, root=first)
        if plan is not None or not budget.left:
            return plan
    return None


@dataclass(frozen=True)
class Correction:
    step: int
    action: ActionName  # what a successful plan does at ``step``
    taken: ActionName  # what the episode did there
    plan: tuple[ActionName, ...]  # the plan from ``step`` on
    nodes: int  # simulated decisions the reflection used


def point_of_no_return(
    scenario: str,
    env_config: dict[str, Any],
    seed: int,
    actions: Sequence[ActionName],
    nodes: int = 1500,
    max_slack: int = 2,
    per_search: int = 300,
) -> Correction | None:
    """The decisive step of a failed episode (``seed``, ``actions`` as driven with
    ``env_config``) and the action that would have kept the exit reachable there; None when the
    replay does not fail as the episode did (another config), when no arrival was found from any
    step, or when the budget (``nodes`` in all, ``per_search`` per step) ran out first."""
    from telldrive.driving import make_env
    from telldrive.driving.actions import action_index, action_names

    env = make_env(scenario, env_config)
    try:
        env.reset(seed=seed)
        base = env.unwrapped
        names = action_names(env)
        states = []
        info: dict[str, Any] = {}
        for name in actions:
            states.append(copy_env(base))
            _, _, terminated, truncated, info = base.step(action_index(env, name))
            if terminated or truncated:
                break
        if len(states) != len(actions) or info.get("success", True):
            return None  # not the failed episode it was said to be
    finally:
        env.close()
    budget = Budget(nodes)
    for i in reversed(range(len(states))):
        if not budget.left:
            return None
        step_budget = Budget(min(per_search, budget.nodes - budget.used))
        plan = search(states[i], step_budget, max_slack)
        budget.used += step_budget.used
        if plan is None:
            continue
        if names[plan[0]] == actions[i]:
            return None  # then step i + 1 was reachable: its search ran out of budget
        break
    else:
        return None  # no arrival found from any step
    return Correction(
        step=i,
        action=names[plan[0]],
        taken=actions[i],
        plan=tuple(names[a] for a in plan),
        nodes=budget.used,
    )
