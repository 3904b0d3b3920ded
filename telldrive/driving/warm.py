"""Compiling the batched simulator's numba kernels ahead of use (``telldrive kernels``); the
kernels themselves are ``telldrive.driving.fast.kernel``."""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from telldrive.driving import make_env
from telldrive.driving.fast import kernel
from telldrive.driving.scene import build_scene
from telldrive.driving.vector import step_group


def warm_kernels(
    scenarios: tuple[str, ...] = ("intersection", "merge", "highway"), steps: int = 40
) -> float:
    """Compile (or load from numba's cache) the kernels a training run calls: a batch of two
    envs per scenario, ``steps`` policy steps of each, plus the Scene of every state (the rule
    teacher's), and the ego vehicle alone on the road. Returns the seconds it took; 0.0 when
    the kernels are off.

    numba compiles a kernel at its first call and caches the machine code beside the source
    (``__pycache__``, or ``NUMBA_CACHE_DIR``): ``make setup`` and the Docker image run it once
    (``telldrive kernels``), so that no process, and no request to a service, pays for the
    compilation (about 20 s).
    """
    if not kernel.enabled():
        return 0.0

    t0 = time.perf_counter()
    for scenario in scenarios:
        envs = [make_env(scenario, {"simulation": "batched"}) for _ in range(2)]
        for i, env in enumerate(envs):
            env.reset(seed=i)
        rng = np.random.default_rng(0)
        for _ in range(steps):
            results = step_group(envs, [int(a) for a in rng.integers(0, 5, size=2)], True)
            for env, r in zip(envs, results, strict=True):
                build_scene(env.unwrapped)
                if r[2] or r[3]:
                    env.reset()
        # the ego vehicle alone: one slot, whose state columns numba types as contiguous
        alone = envs[0]
        alone.reset(seed=0)
        raw: Any = alone.unwrapped
        raw.road.vehicles = [raw.vehicle]
        for _ in range(3):
            step_group([alone], [1], True)
        for env in envs:
            env.close()
    return time.perf_counter() - t0
