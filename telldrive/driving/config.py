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


def validate_config(defaults: dict[str, Any], overrides: dict[str, Any]) -> None:
    """Reject unknown keys and wrong types, naming them."""
    if not isinstance(overrides, dict):
        raise ConfigError(f"an env config must be a JSON object, got {type(overrides).__name__}")
    _check(defaults, overrides, "")
    if overrides.get("ego_policy", "agent") not in ("agent", "idm"):
        raise ConfigError(
            f"config key 'ego_policy' must be 'agent' or 'idm', got {overrides['ego_policy']!r}"
        )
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
