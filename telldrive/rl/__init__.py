"""The DRL student: attention-fusion policy, PPO with teacher guidance, checkpoints."""

from telldrive.rl.checkpoint import CheckpointError, load_checkpoint
from telldrive.rl.config import ALGOS, TrainConfig
from telldrive.rl.networks import StudentPolicy

__all__ = ["ALGOS", "CheckpointError", "StudentPolicy", "TrainConfig", "load_checkpoint"]
