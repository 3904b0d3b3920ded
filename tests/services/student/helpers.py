"""Real checkpoints in a few milliseconds: a fresh StudentPolicy saved in the trainer's format."""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path
from typing import Any

import torch

from telldrive.rl import TrainConfig
from telldrive.rl.checkpoint import ObservationSpec, save_checkpoint
from telldrive.rl.networks import StudentPolicy


@lru_cache(maxsize=4)
def env_action_names(scenario: str) -> tuple[str, ...]:
    from telldrive.driving import action_names, make_env

    return tuple(action_names(make_env(scenario)))


def example_observation(value: float = 0.1) -> list[list[float]]:
    """An observation in the default layout: 10 Kinematics rows (3 vehicles), 8 ego-state rows."""
    rows = [[1.0] + [value] * 6 for _ in range(3)]
    return rows + [[0.0] * 7 for _ in range(7)] + [[1.0] + [-value] * 6 for _ in range(8)]


def make_checkpoint(
    path: Path,
    scenario: str = "intersection",
    algo: str = "v-ppo",
    seed: int = 0,
    shape: tuple[int, int] | None = None,
    hidden: int = 128,
    env_config: dict[str, Any] | None = None,
) -> Path:
    """A checkpoint as the trainer writes it; shape: the scenario's default layout [18, 7]."""
    from telldrive.driving.observation import observation_shape

    shape = shape or observation_shape(scenario)
    torch.manual_seed(seed)
    names = env_action_names(scenario)
    policy = StudentPolicy(shape[0] * shape[1], len(names), algo, hidden)  # type: ignore[arg-type]
    cfg = TrainConfig(
        scenario=scenario,  # type: ignore[arg-type]
        algo=algo,  # type: ignore[arg-type]
        steps=1,
        hidden=hidden,
        env_config=env_config or {},
    )
    return save_checkpoint(path, policy, cfg, ObservationSpec(shape, names), {"global_step": 0})
