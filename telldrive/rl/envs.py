"""The training envs: each scenario env wrapped in ``SceneInfo`` (the info a rollout needs, and
the Scene of each state while the teacher guides), ``cfg.num_envs`` of them in a vector env."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import torch

from telldrive.driving import make_env, scene_from_env
from telldrive.rl.config import TrainConfig
from telldrive.rl.vecenv import VectorEnv

#: The info keys a training env passes on (highway-env's per-step info is much larger, and every
#: key costs pickling and stacking in the vector env on every step).
INFO_KEYS = ("success", "crashed", "speed")


class SceneInfo(gym.Wrapper):
    """Keeps only ``INFO_KEYS`` of the info and adds the Scene (JSON) of the state the policy acts
    on next as ``info["scene"]`` while scenes are enabled."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.scenes = True

    def set_scenes(self, enabled: bool) -> bool:
        self.scenes = enabled
        return enabled

    def _info(self, info: dict[str, Any]) -> dict[str, Any]:
        out = {k: info[k] for k in INFO_KEYS if k in info}
        if self.scenes:
            out["scene"] = scene_from_env(self.env).model_dump_json()
        return out

    def reset(self, **kwargs: Any) -> Any:
        obs, info = self.env.reset(**kwargs)
        return obs, self._info(info)

    def step(self, action: Any) -> Any:
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs, reward, terminated, truncated, self._info(info)


def _env_fn(scenario: str, env_config: dict[str, Any]) -> Callable[[], gym.Env]:
    def make() -> gym.Env:
        torch.set_num_threads(1)
        return SceneInfo(make_env(scenario, env_config))

    return make


#: The simulation of the training envs where the env config does not name one: the batched
#: simulator (the same trajectories as "fast" and "stock"; bench/results/envs-16-vs-2.md).
TRAIN_SIMULATION = "batched"


def train_env_config(cfg: TrainConfig) -> dict[str, Any]:
    """The env config of the training envs: ``cfg.env_config``, ``simulation`` defaulting to
    ``TRAIN_SIMULATION``."""
    return {"simulation": TRAIN_SIMULATION, **cfg.env_config}


def probe_env(cfg: TrainConfig) -> gym.Env:
    """One env as the run trains on (``train_env_config``). Raises ``BatchedUnsupported`` (a
    ValueError) naming the key where the batched simulation cannot reproduce ``cfg.env_config``,
    so that a run is refused before it starts."""
    from telldrive.driving.batched import BatchedUnsupported

    try:
        return make_env(cfg.scenario, train_env_config(cfg))
    except BatchedUnsupported as exc:
        if "simulation" in cfg.env_config:
            raise
        hint = 'the training envs are batched by default: set "simulation": "fast" to simulate'
        raise BatchedUnsupported(f"{exc}; {hint} them one by one") from None


def make_vector_env(cfg: TrainConfig, local: int | None = None) -> VectorEnv:
    """``cfg.num_envs`` envs, the first ``local`` in this process (see telldrive.rl.vecenv).

    With ``simulation: "batched"`` (the default, ``train_env_config``) the envs are simulated
    in batches: by default half in this process and half in one worker (two cores), each half
    one batch. With ``"fast"`` or ``"stock"``, one env per worker process (``local`` default 1).
    """
    env_config = train_env_config(cfg)
    fns = [_env_fn(cfg.scenario, env_config) for _ in range(cfg.num_envs)]
    if env_config["simulation"] == "batched":
        here = -(-cfg.num_envs // 2) if local is None else local
        rest = max(cfg.num_envs - here, 1)
        return VectorEnv(fns, local=here, context="fork", group=rest, batched=True)
    return VectorEnv(fns, local=1 if local is None else local, context="fork")
