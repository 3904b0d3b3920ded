"""A gymnasium vector env whose envs are simulated as one batch (``simulation: "batched"``).

``BatchedVectorEnv(fns)`` behaves like ``telldrive.rl.vecenv.VectorEnv(fns, local=len(fns))``
(gymnasium's same-step autoreset: ``info["final_obs"]`` / ``info["final_info"]``, infos stacked
as gymnasium stacks them), but one call steps the vehicles of every env together
(``telldrive.driving.batched``): env i of a batch follows exactly the trajectory it follows alone.
Each env keeps its wrappers, its own random generator, observation, reward and reset.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np

from telldrive.driving import batched

__all__ = [
    "BatchedVectorEnv",
    "PerEnvVectorEnv",
    "same_step",
    "seed_list",
    "stack_steps",
    "step_group",
]


def seed_list(seed: int | Sequence[int | None] | None, n: int) -> list[int | None]:
    """Per-env reset seeds: an int seeds env i with ``seed + i``, None leaves them unseeded."""
    if seed is None:
        seeds: list[int | None] = [None] * n
    elif isinstance(seed, int):
        seeds = [seed + i for i in range(n)]
    else:
        seeds = list(seed)
    if len(seeds) != n:
        raise ValueError(f"{len(seeds)} seeds for {n} envs")
    return seeds


def same_step(env: gym.Env, action: Any) -> tuple[Any, Any, bool, bool, dict[str, Any]]:
    """``env.step(action)``, and a reset in the same step when the episode ended (gymnasium's
    AutoresetMode.SAME_STEP: the reset observation, the ended one in ``info["final_obs"]``)."""
    obs, reward, terminated, truncated, info = env.step(action)
    if terminated or truncated:
        final_obs, final_info = obs, info
        obs, reset_info = env.reset()
        info = {"final_info": final_info, "final_obs": final_obs, **reset_info}
    return obs, reward, terminated, truncated, info


def step_group(envs: list[gym.Env], actions: Sequence[Any], batched: bool) -> list[Any]:
    """``same_step`` of every env of a group, simulated as one batch first when ``batched``."""
    if batched:
        from telldrive.driving.batched import presimulate

        presimulate(envs, actions)
    return [same_step(env, a) for env, a in zip(envs, actions, strict=True)]


def stack_steps(
    vec: gym.vector.VectorEnv, results: list[Any]
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
    """The per-env step results as a vector env returns them (infos stacked as gymnasium's)."""
    infos: dict[str, Any] = {}
    for i, r in enumerate(results):
        infos = vec._add_info(infos, r[4], i)
    return (
        np.stack([r[0] for r in results]),
        np.array([r[1] for r in results], dtype=np.float64),
        np.array([r[2] for r in results], dtype=np.bool_),
        np.array([r[3] for r in results], dtype=np.bool_),
        infos,
    )


class PerEnvVectorEnv(gym.vector.VectorEnv):
    """A vector env of separate gymnasium envs (this one, ``telldrive.rl.vecenv.VectorEnv``):
    its reset is one reset per env (``_reset_each``), the results stacked."""

    def _reset_each(self, kwargs: list[dict[str, Any]]) -> list[tuple[Any, dict[str, Any]]]:
        """``reset(**kwargs[i])`` of every env i, in order."""
        raise NotImplementedError

    def reset(
        self,
        *,
        seed: int | Sequence[int | None] | None = None,
        options: dict[str, Any] | None = None,
    ) -> tuple[np.ndarray, dict[str, Any]]:
        seeds = seed_list(seed, self.num_envs)
        results = self._reset_each([{"seed": s, "options": options} for s in seeds])
        infos: dict[str, Any] = {}
        for i, (_, info) in enumerate(results):
            infos = self._add_info(infos, info, i)
        return np.stack([obs for obs, _ in results]), infos


class BatchedVectorEnv(PerEnvVectorEnv):
    """``len(env_fns)`` envs of one scenario in this process, simulated as one batch."""

    def __init__(self, env_fns: Sequence[Callable[[], gym.Env]]) -> None:
        if len(env_fns) < 1:
            raise ValueError(
                f"BatchedVectorEnv needs a batch size of at least 1, got {len(env_fns)}"
            )
        self.envs = [fn() for fn in env_fns]
        raw = [env.unwrapped for env in self.envs]
        for k, env in enumerate(raw):
            if getattr(env, "config", {}).get("simulation") != "batched":
                raise batched.BatchedUnsupported(
                    f"env {k}: a BatchedVectorEnv needs env config simulation 'batched', got "
                    f"{getattr(env, 'config', {}).get('simulation')!r}"
                )
        scenarios = {getattr(env, "scenario", type(env).__name__) for env in raw}
        if len(scenarios) != 1:
            raise batched.BatchedUnsupported(
                f"a batch holds one scenario, got {', '.join(sorted(scenarios))}"
            )
        self.num_envs = len(self.envs)
        self.single_observation_space = self.envs[0].observation_space
        self.single_action_space = self.envs[0].action_space
        self.observation_space = gym.vector.utils.batch_space(
            self.single_observation_space, self.num_envs
        )
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, self.num_envs)
        self.metadata = {"autoreset_mode": gym.vector.AutoresetMode.SAME_STEP}
        self.closed = False

    def _reset_each(self, kwargs: list[dict[str, Any]]) -> list[tuple[Any, dict[str, Any]]]:
        return [env.reset(**kw) for env, kw in zip(self.envs, kwargs, strict=True)]

    def step(
        self, actions: Any
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        actions = list(actions)
        if len(actions) != self.num_envs:
            raise ValueError(f"{len(actions)} actions for {self.num_envs} envs")
        return stack_steps(self, step_group(self.envs, actions, batched=True))

    def call(self, name: str, *args: Any, **kwargs: Any) -> tuple[Any, ...]:
        out = []
        for env in self.envs:
            attr = env.get_wrapper_attr(name)
            out.append(attr(*args, **kwargs) if callable(attr) else attr)
        return tuple(out)

    def close(self, **kwargs: Any) -> None:
        if self.closed:
            return
        self.closed = True
        for env in self.envs:
            env.close()
