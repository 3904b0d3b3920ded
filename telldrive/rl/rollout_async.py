"""``collect_rollout`` without the barrier at every step: each env steps at its own pace.

A lockstep rollout waits at every step for the slowest env, and an env's step is not always
the same work: an episode that ends resets in the same step (several times a step's work), and
the traffic varies. Here the policy answers each env on its own as soon as its step comes back,
so while one env resets the others keep stepping.

The result is bit for bit ``telldrive.rl.rollout.collect_rollout``'s: each env draws from its
own generator, ``forward`` gives a row the same numbers whatever rows share its batch, and every
number lands at its (step, env) cell whatever order the envs answer in. Step-wise teacher
labelling (``guide_prob > 0``) asks the teacher for whole columns of envs, so it runs lockstep.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from telldrive.rl.buffer import Rollout
from telldrive.rl.rollout import (
    Labeler,
    RolloutShard,
    RolloutTask,
    collect_rollout,
    forward,
    sample,
    scene_column,
)


def collect_rollout_async(
    policy: torch.nn.Module,
    envs: Any,
    task: RolloutTask,
    n_actions: int,
    label: Labeler | None = None,
    should_stop: Callable[[], bool] | None = None,
) -> RolloutShard | None:
    """``collect_rollout(policy, envs, task, n_actions, label, should_stop)``, with each env at
    its own pace on a vector env with ``send``/``ready`` (telldrive.rl.vecenv.VectorEnv)."""
    if (task.guided and task.guide_prob > 0) or not hasattr(envs, "ready"):
        return collect_rollout(policy, envs, task, n_actions, label, should_stop)
    n, T = len(task.reset_seeds), task.steps
    envs.call("set_scenes", task.guided)
    obs, info = envs.reset(seed=list(task.reset_seeds))
    gens = [np.random.default_rng(s) for s in task.sampler_seeds]
    ro = Rollout.empty(T, n, tuple(obs.shape[1:]))
    first = scene_column(info, n) if task.guided else [None] * n
    scenes: list[list[str | None]] = [[None] * n for _ in range(T)] if task.guided else []
    ep_return = np.full((T, n), np.nan)
    ep_success = np.full((T, n), np.nan)
    running = np.zeros(n)
    last_obs = np.array(obs)
    t = [0] * n  # the step each env is at

    def act(e: int, o: np.ndarray, scene: str | None) -> None:
        """Choose env e's action at its step t[e] in state o, record it, start the step."""
        log_probs, values = forward(policy, o[None])
        u = gens[e].random(2)  # [action, guide coin], as collect_rollout draws them
        a = sample(log_probs[0], u[0])
        k = t[e]
        ro.obs[k, e], ro.actions[k, e] = o, a
        ro.logp[k, e] = log_probs[0, a]
        ro.values[k, e] = values[0]
        if task.guided:
            scenes[k][e] = scene
        envs.send(e, np.int64(a))

    try:
        for e in range(n):
            act(e, obs[e], first[e])
        while envs.in_flight:
            if should_stop is not None and should_stop():
                return None
            for e, (o, r, terminated, truncated, inf) in envs.ready():
                k = t[e]
                reward = np.array([r], np.float64).astype(np.float32)
                running[e] += reward[0]
                if truncated:  # bootstrap a time-limit truncation with V(final_obs)
                    _, v_final = forward(policy, np.asarray(inf["final_obs"])[None])
                    reward += task.gamma * v_final * (~np.array([terminated]))
                ro.rewards[k, e], ro.dones[k, e] = reward[0], terminated or truncated
                if terminated or truncated:
                    ep_return[k, e] = running[e]
                    ep_success[k, e] = float(inf["final_info"]["success"])
                    running[e] = 0.0
                t[e] = k + 1
                if t[e] < T:
                    scene = inf.get("scene") if task.guided else None
                    act(e, o, None if scene is None else str(scene))
                else:
                    last_obs[e] = o
    finally:
        envs.drain()
    _, last_values = forward(policy, last_obs)
    return RolloutShard(
        rollout=ro,
        last_values=last_values,
        scenes=scenes,
        advice_mask=np.zeros((T, n), bool),
        teacher_probs=np.zeros((T, n, n_actions), np.float32),
        ep_return=ep_return,
        ep_success=ep_success,
    )
