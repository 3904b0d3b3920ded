"""The same small loops against one checkout of the code, to compare two commits A/B.

    python bench/ab_tree.py TREE     # TREE: a checkout (git worktree) of the commit to measure

Run it alternately for the two trees, a few times each, and compare the minimum of the runs:
on a shared machine the minimum is what moves least. It prints, for the code in TREE (imported
first, which it asserts):

- the numpy engine's decision time, v-ppo and la-ppo [us] (``values()``, min of 7 x 3000 calls);
- ms per env step of each scenario with the fast and the batched simulation (120 seeded random
  steps, resets included);
- prompt building, ms per scene (30 scenes of the three scenarios, min of 7 passes).

Used in bench/results/layout-check.md.
"""

from __future__ import annotations

import asyncio
import sys
import tempfile
import time
from pathlib import Path

TREE = str(Path(sys.argv[1]).resolve())
sys.path.insert(0, TREE)

import numpy as np  # noqa: E402
import torch  # noqa: E402

import telldrive  # noqa: E402

assert telldrive.__file__.startswith(TREE), telldrive.__file__


def engine_us() -> dict[str, float]:
    try:
        from services.student.fast.engine import NumpyEngine
    except ImportError:  # before the speed layer had its own package
        from services.student.engine import NumpyEngine  # type: ignore[attr-defined,no-redef]
    from telldrive.rl.checkpoint import load_checkpoint
    from tests.services.student.helpers import make_checkpoint

    torch.set_num_threads(1)
    out = {}
    with tempfile.TemporaryDirectory() as d:
        for algo in ("v-ppo", "la-ppo"):
            policy = load_checkpoint(make_checkpoint(Path(d) / algo, algo=algo, seed=1))[0]
            engine = NumpyEngine(policy, (18, 7))
            engine.input[0] = np.random.default_rng(0).uniform(-1, 1, (18, 7))
            best = float("inf")
            for _ in range(7):
                t0 = time.perf_counter()
                for _ in range(3000):
                    engine.values()
                best = min(best, (time.perf_counter() - t0) / 3000 * 1e6)
            out[algo] = best
    return out


def env_ms() -> dict[str, float]:
    from telldrive.driving import make_env

    out = {}
    for scenario in ("intersection", "merge", "highway"):
        for sim in ("fast", "batched"):
            env = make_env(scenario, {"simulation": sim})
            rng = np.random.default_rng(0)
            env.reset(seed=0)
            t0 = time.perf_counter()
            for n in range(1, 121):
                _, _, terminated, truncated, _ = env.step(int(rng.integers(5)))
                if terminated or truncated:
                    env.reset(seed=n)
            out[f"{scenario} {sim}"] = (time.perf_counter() - t0) / 120 * 1e3
            env.close()
    return out


def prompt_ms() -> float:
    from telldrive.driving import make_env, scene_from_env
    from telldrive.teachers.config import EngineConfig
    from telldrive.teachers.engine import open_engine
    from telldrive.teachers.metrics import NullMetrics

    scenes = []
    for scenario in ("intersection", "merge", "highway"):
        env = make_env(scenario)
        env.reset(seed=1)
        for _ in range(10):
            scenes.append(scene_from_env(env))
            env.step(1)

    async def run() -> float:
        async with open_engine(EngineConfig.from_env(memory_url=None), NullMetrics()) as engine:
            best = float("inf")
            for _ in range(7):
                t0 = time.perf_counter()
                for scene in scenes:
                    await engine.messages(scene)
                best = min(best, (time.perf_counter() - t0) / len(scenes) * 1e3)
            return best

    return asyncio.run(run())


if __name__ == "__main__":
    engine = engine_us()
    print("engine us: " + ", ".join(f"{k} {v:.1f}" for k, v in engine.items()))
    print("env ms/step: " + ", ".join(f"{k} {v:.2f}" for k, v in env_ms().items()))
    print(f"prompt ms/scene: {prompt_ms():.3f}")
