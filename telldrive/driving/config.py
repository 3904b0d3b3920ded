"""Scenario configuration: highway-env config keys, validated (highway-env ignores unknown keys)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from telldrive.driving.vehicles import TrafficConfig


class ConfigError(ValueError):
    """A bad scenario configuration; the message names the offending key."""


def _type_ok(default: Any, value: Any) -> bool:
    if default is None or value is None:
        return True
    if isinstance(default, bool):
        return isinstance(value, bool)
    if isinstance(default, (int, float)):
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if isinstance(default, (list, tuple)):
        return isinstance(value, (list, tuple))
    if isinstance(default, dict):
        return isinstance(value, dict)
    return isinstance(value, type(default))


def _check(defaults: dict[str, Any], overrides: dict[str, Any], prefix: str) -> None:
    for key, value in overrides.items():
        name = f"{prefix}{key}"
        if key not in defaults:
            known = ", ".join(sorted(defaults))
            raise ConfigError(f"unknown config key {name!r} (known: {known})")
        default = defaults[key]
        if not _type_ok(default, value):
            raise ConfigError(
                f"config key {name!r} must be {type(default).__name__}, "
                f"got {type(value).__name__} ({value!r})"
            )
        # Observation and action sub-configs may switch "type", which changes the valid keys;
        # only their shared keys are checked then.
        if isinstance(default, dict) and isinstance(value, dict) and key != "features_range":
            if key in ("observation", "action") and value.get("type", default.get("type")) != (
                default.get("type")
            ):
                continue
            if key == "traffic":
                continue
            _check(default, value, f"{name}.")


#: The values the project supports for keys whose other values highway-env accepts but the
#: project cannot run (the policies, the Scene and the ego-state rows are built on these).
CHOICES: dict[str, tuple[Any, ...]] = {
    "observation.type": ("Kinematics",),  # the student's o_t and the ego-state rows build on it
    "observation.features": (["presence", "x", "y", "vx", "vy", "cos_h", "sin_h"],),
    "observation.absolute": (False,),
    "observation.order": ("sorted",),
    "action.type": ("DiscreteMetaAction",),  # the paper's five maneuvers
    "action.longitudinal": (True,),
    "action.lateral": (True,),
    "ego_policy": ("agent", "idm"),
    "simulation": ("fast", "stock", "batched"),  # telldrive.driving.fast.SIMULATIONS
    "controlled_vehicles": (1,),  # one ego vehicle
}

#: Bounds of numeric keys: (low, high, integer). Outside them highway-env fails deep inside or
#: simulates something else without a word (a negative duration ends every episode at once).
BOUNDS: dict[str, tuple[float, float, bool]] = {
    "duration": (1, 3600, True),  # [s]
    "simulation_frequency": (1, 1000, True),  # [Hz]
    "policy_frequency": (1, 1000, True),  # [Hz]
    "vehicles_count": (0, 500, True),
    "initial_vehicle_count": (0, 500, True),
    "lanes_count": (1, 10, True),
    "spawn_probability": (0, 1, False),
    "vehicles_density": (0.01, 100, False),
    "ego_spacing": (0.01, 100, False),
    "ego_speed": (0, 60, False),  # [m/s]
    "ego_start": (0, 300, False),  # [m]
    "goal_x": (1, 1000, False),  # [m]
    "screen_width": (1, 10000, True),
    "screen_height": (1, 10000, True),
    "scaling": (0.01, 1000, False),
    # At least 2: highway-env's Road.close_objects_to reads a count of 0 other vehicles as
    # "every one", so with 1 the observation grows with the traffic, outside its declared space.
    "observation.vehicles_count": (2, 100, True),
}


def _lookup(overrides: dict[str, Any], path: str) -> tuple[bool, Any]:
    node: Any = overrides
    for part in path.split("."):
        if not isinstance(node, dict) or part not in node:
            return False, None
        node = node[part]
    return True, node


def _check_values(overrides: dict[str, Any]) -> None:
    for path, choices in CHOICES.items():
        present, value = _lookup(overrides, path)
        if present and not any(value == c and type(value) is type(c) for c in choices):
            expected = " or ".join(repr(c) for c in choices)
            raise ConfigError(f"config key {path!r} must be {expected}, got {value!r}")
    for path, (low, high, integer) in BOUNDS.items():
        present, value = _lookup(overrides, path)
        if not present or value is None:
            continue
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"config key {path!r} must be a number, got {value!r}")
        if integer and value != int(value):
            raise ConfigError(f"config key {path!r} must be a whole number, got {value!r}")
        if not low <= value <= high:
            raise ConfigError(f"config key {path!r} must be in [{low:g}, {high:g}], got {value!r}")
    for path in ("reward_speed_range", "action.target_speeds"):
        present, value = _lookup(overrides, path)
        if not present:
            continue
        numbers = isinstance(value, list) and all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and 0 <= v <= 100 for v in value
        )
        if not numbers or not value or sorted(value) != value or len(set(value)) != len(value):
            raise ConfigError(
                f"config key {path!r} must be a non-empty, increasing list of speeds in "
                f"[0, 100] m/s, got {value!r}"
            )
        if path == "reward_speed_range" and len(value) != 2:
            raise ConfigError(f"config key {path!r} must be [low, high], got {value!r}")


def validate_config(defaults: dict[str, Any], overrides: dict[str, Any]) -> None:
    """Reject unknown keys, wrong types and unsupported values, naming them."""
    if not isinstance(overrides, dict):
        raise ConfigError(f"an env config must be a JSON object, got {type(overrides).__name__}")
    _check(defaults, overrides, "")
    _check_values(overrides)
    if "traffic" in overrides:
        merged = {**defaults.get("traffic", {}), **overrides["traffic"]}
        try:
            TrafficConfig(**merged)
        except ValidationError as exc:
            err = exc.errors()[0]
            loc = ".".join(str(p) for p in err["loc"])
            raise ConfigError(f"config key 'traffic.{loc}': {err['msg']}") from None


def load_config_file(path: str | Path) -> dict[str, Any]:
    """Read a JSON file of env config overrides."""
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise ConfigError(f"cannot read env config {str(p)!r}: {exc.strerror}") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ConfigError(
            f"env config {str(p)!r} is not valid JSON: {exc.msg} (line {exc.lineno})"
        ) from None
    if not isinstance(data, dict):
        raise ConfigError(f"env config {str(p)!r} must hold a JSON object")
    return data
