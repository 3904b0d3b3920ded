"""The driving scenarios: highway-env envs, observation, actions, TTCP risk and scenes.

Importing this package registers ``telldrive/intersection-v0``, ``telldrive/merge-v0`` and
``telldrive/highway-v0`` with gymnasium.
"""

from __future__ import annotations

import copy
from typing import Any

import gymnasium as gym

from telldrive.driving.actions import action_index, action_indices, action_names
from telldrive.driving.config import ConfigError, load_config_file, validate_config
from telldrive.driving.envs import SCENARIO_CLASSES
from telldrive.driving.scene import FEATURE_DIM, scene_features, scene_from_env
from telldrive.driving.text import describe_scene
from telldrive.schemas import SCENARIOS

__all__ = [
    "FEATURE_DIM",
    "SCENARIOS",
    "ConfigError",
    "action_index",
    "action_indices",
    "action_names",
    "check_config",
    "default_config",
    "describe_scene",
    "env_id",
    "load_config_file",
    "make_env",
    "scene_features",
    "scene_from_env",
    "validate_config",
]


def env_id(scenario: str) -> str:
    return f"telldrive/{scenario}-v0"


def _scenario_class(scenario: str) -> Any:
    if scenario not in SCENARIO_CLASSES:
        raise ConfigError(f"unknown scenario {scenario!r}; expected one of {', '.join(SCENARIOS)}")
    return SCENARIO_CLASSES[scenario]


def deep_merge(base: dict[str, Any], delta: dict[str, Any]) -> dict[str, Any]:
    out = copy.deepcopy(base)
    for key, value in delta.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict) and key != "features_range":
            out[key] = deep_merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def default_config(scenario: str) -> dict[str, Any]:
    """The full highway-env config of a scenario (a fresh copy)."""
    return copy.deepcopy(_scenario_class(scenario).default_config())


def check_config(scenario: str, overrides: dict[str, Any]) -> None:
    """Raise ConfigError naming the first unknown key or wrong type of ``overrides``."""
    validate_config(_scenario_class(scenario).default_config(), overrides)


def make_env(
    scenario: str,
    config: dict[str, Any] | None = None,
    seed: int | None = None,
    render_mode: str | None = None,
) -> gym.Env:
    """A gymnasium env for a scenario, with validated config overrides.

    With ``seed``, the first ``reset()`` (without a seed) replays the same episode for the
    same seed: the seed is applied on that first reset.
    """
    cls = _scenario_class(scenario)
    defaults = cls.default_config()
    overrides = copy.deepcopy(config or {})
    validate_config(defaults, overrides)
    # highway-env replaces nested dicts whole; merge so that a partial override keeps the rest.
    env = gym.make(
        env_id(scenario), config=deep_merge(defaults, overrides), render_mode=render_mode
    )
    if seed is not None:
        env = _SeedOnFirstReset(env, seed)
    return env


class _SeedOnFirstReset(gym.Wrapper):
    def __init__(self, env: gym.Env, seed: int) -> None:
        super().__init__(env)
        self._pending_seed: int | None = seed
        self.action_space.seed(seed)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> Any:
        if seed is None and self._pending_seed is not None:
            seed = self._pending_seed
        self._pending_seed = None
        return self.env.reset(seed=seed, options=options)


def _register() -> None:
    for name, cls in SCENARIO_CLASSES.items():
        if env_id(name) not in gym.registry:
            gym.register(
                id=env_id(name),
                entry_point=f"{cls.__module__}:{cls.__name__}",
                # The scenario's own duration truncates; no extra TimeLimit wrapper.
                max_episode_steps=None,
            )


_register()
