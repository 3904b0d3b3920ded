"""The one place that maps the paper's action names to an env's action indices.

Indices come from the env's own action type (``DiscreteMetaAction.actions_indexes``), never from
hard-coded ids: highway-env orders meta-actions differently per configuration (HighwayEnv #316).
"""

from __future__ import annotations

from typing import Any

from telldrive.schemas import ACTIONS, ActionName

#: Paper action name -> highway-env meta-action label.
META_ACTION: dict[ActionName, str] = {
    "slow_down": "SLOWER",
    "cruise": "IDLE",
    "speed_up": "FASTER",
    "turn_left": "LANE_LEFT",
    "turn_right": "LANE_RIGHT",
}
_NAME_OF_META = {v: k for k, v in META_ACTION.items()}


def action_indices(env: Any) -> dict[ActionName, int]:
    """Name -> index in ``env.action_space`` for every paper action the env supports."""
    indexes: dict[str, int] = env.unwrapped.action_type.actions_indexes
    return {name: indexes[meta] for name, meta in META_ACTION.items() if meta in indexes}


def action_names(env: Any) -> list[ActionName]:
    """Action names in the order of the env's indices."""
    actions: dict[int, str] = env.unwrapped.action_type.actions
    return [_NAME_OF_META[actions[i]] for i in sorted(actions)]


def action_index(env: Any, name: str) -> int:
    table = action_indices(env)
    if name not in table:
        raise ValueError(f"unknown action {name!r}; expected one of {', '.join(ACTIONS)}")
    return table[name]


def available_action_names(env: Any) -> list[ActionName]:
    """Actions that change something now (highway-env's ``get_available_actions``)."""
    names = action_names(env)
    if not hasattr(env.unwrapped.vehicle, "speed_index"):
        return ["cruise"]  # highway-env's IDM drives the ego vehicle (ego_policy="idm")
    return [names[i] for i in env.unwrapped.get_available_actions()]
