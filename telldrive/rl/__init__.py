"""The DRL student: attention-fusion policy, PPO with teacher guidance, checkpoints.

The names below load on first use, so that ``telldrive.rl.config`` (what the CLI reads its
training options from) imports without torch.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from telldrive.rl.checkpoint import CheckpointError, load_checkpoint
    from telldrive.rl.config import ALGOS, TrainConfig
    from telldrive.rl.networks import StudentPolicy

_HOMES = {
    "CheckpointError": "telldrive.rl.checkpoint",
    "load_checkpoint": "telldrive.rl.checkpoint",
    "ALGOS": "telldrive.rl.config",
    "TrainConfig": "telldrive.rl.config",
    "StudentPolicy": "telldrive.rl.networks",
}

__all__ = ["ALGOS", "CheckpointError", "StudentPolicy", "TrainConfig", "load_checkpoint"]


def __getattr__(name: str) -> Any:
    if name in _HOMES:
        return getattr(importlib.import_module(_HOMES[name]), name)
    raise AttributeError(f"module 'telldrive.rl' has no attribute {name!r}")
