"""The compiled kernels of the batched simulator (``telldrive/driving/fast/kernel.py``, issue 17).

The kernels must give the numpy code's values bit for bit: the batched simulator with them on
against the same envs with them off (``TELLDRIVE_KERNEL=0``'s path), the lane geometry on many
points, and the dot-product variant that the import-time check picks.
"""

from __future__ import annotations

import copy
import os
import subprocess
import sys
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest

from telldrive.driving import batched, make_env
from telldrive.driving.fast import kernel

pytestmark = pytest.mark.skipif(not kernel.enabled(), reason=f"kernels off: {kernel.reason()}")


@pytest.fixture
def toggle() -> Iterator[Any]:
    """A function that turns the kernels on or off for the Batches made after it."""
    on = kernel._K

    def set_(enabled: bool) -> None:
        kernel._K = on if enabled else False

    yield set_
    kernel._K = on


def _bits(x: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(x, dtype=np.float64).view(np.int64)


def _state(env: Any) -> list[tuple[Any, ...]]:
    return [
        (*v.position, v.heading, v.speed, v.lane_index, v.target_lane_index, v.crashed)
        for v in env.road.vehicles
    ]


@pytest.mark.parametrize("scenario", ["intersection", "merge", "highway"])
def test_kernels_simulate_what_numpy_simulates(scenario: str, toggle: Any) -> None:
    """A batch of 4 envs stepped 12 policy steps (180 simulation steps) with the kernels and a
    deep copy of it without: every vehicle's position, heading, speed, lanes and crash flag are
    the same float bits at every step."""
    config = {"simulation": "batched", "duration": 100}
    envs = [make_env(scenario, config).unwrapped for _ in range(4)]
    for k, env in enumerate(envs):
        env.reset(seed=300 + k)
    copies = copy.deepcopy(envs)
    rng = np.random.default_rng(3)
    for step in range(12):
        actions = rng.integers(5, size=len(envs)).tolist()
        toggle(True)
        batched.simulate(envs, actions)
        toggle(False)
        batched.simulate(copies, actions)
        for a, b in zip(envs, copies, strict=True):
            assert _state(a) == _state(b), f"step {step} differs"


@pytest.mark.parametrize("scenario", ["intersection", "merge"])
def test_lane_geometry_is_numpys_on_many_points(scenario: str, toggle: Any) -> None:
    """Coordinates on every lane (straight, sine and circular) and the closest lane of 2,000
    points around the road, with and without the kernels."""
    env = make_env(scenario, {"simulation": "batched"}).unwrapped
    env.reset(seed=1)
    table, _ = env.road.network._lane_table()
    rng = np.random.default_rng(0)
    here = np.array([v.position for v in env.road.vehicles])
    points = rng.uniform(here.min(0) - 60, here.max(0) + 60, size=(2000, 2))
    headings = rng.uniform(-4, 4, size=2000)
    toggle(True)
    s1, r1 = table.coordinates_many(points)
    c1 = table.closest_many(points, headings)
    toggle(False)
    s0, r0 = table.coordinates_many(points)
    c0 = np.argmin(table.distances_many(points, headings), axis=1)
    assert np.array_equal(_bits(s1), _bits(s0))
    assert np.array_equal(_bits(r1), _bits(r0))
    assert np.array_equal(c1, c0)


def test_the_chosen_dot_product_is_numpys() -> None:
    """The variant the import-time check chose equals np.vecdot on fresh pairs, and the other
    variant does not (the check can tell them apart)."""
    k = kernel.kernels()
    rng = np.random.default_rng(11)
    a = rng.normal(size=(20000, 2)) * 10.0 ** rng.uniform(-2, 3, size=(20000, 1))
    b = rng.normal(size=(20000, 2))
    got, other = np.empty(len(a)), np.empty(len(a))
    k.dots(a, b, k.use_fma, got)
    k.dots(a, b, not k.use_fma, other)
    assert np.array_equal(_bits(got), _bits(np.vecdot(a, b)))
    assert not np.array_equal(_bits(other), _bits(got))
    assert kernel.DOT_VARIANT in ("plain", "fma")


def test_kernels_can_be_turned_off() -> None:
    """``TELLDRIVE_KERNEL=0`` runs the numpy code and says so."""
    code = "from telldrive.driving.fast import kernel;print(kernel.enabled(), kernel.reason())"
    env = {**os.environ, "TELLDRIVE_KERNEL": "0"}
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True
    )
    assert out.stdout.strip() == "False TELLDRIVE_KERNEL=0"


@pytest.mark.parametrize("scenario", ["intersection", "merge", "highway"])
def test_scenes_are_numpys(scenario: str, toggle: Any) -> None:
    """The Scene (paths along the routes, conflicts, TTCP) built with the kernels equals the one
    built without, and so do the ego-state rows of the observation, over 3 episodes."""
    from telldrive.driving.observation import ego_rows
    from telldrive.driving.scene import build_scene

    scenes = 0
    for seed in range(3):
        env = make_env(scenario, {"simulation": "batched"})
        env.reset(seed=70 + seed)
        for step in range(10):
            toggle(True)
            a = build_scene(env.unwrapped)
            toggle(False)
            b = build_scene(env.unwrapped)
            assert a == b, f"seed {70 + seed} step {step}"
            assert np.array_equal(_bits(ego_rows(a)), _bits(ego_rows(b)))
            scenes += 1
            toggle(True)
            if any(env.step(step % 5)[2:4]):
                break
        env.close()
    assert scenes >= 10


def _signatures() -> dict[str, int]:
    from telldrive.driving.fast import _compiled

    return {
        name: len(f.signatures)
        for name, f in vars(_compiled).items()
        if hasattr(f, "signatures") and hasattr(f, "py_func")
    }


def test_warm_compiles_what_training_calls() -> None:
    """After ``warm_kernels()`` (what ``telldrive kernels`` and ``make setup`` run), the training
    path compiles nothing new: the vector env's batches of 3 and 1 on every scenario, their
    resets (the intersection's warm-up on the simulator), their Scenes, and the ego vehicle left
    alone (one slot: numba types its state columns as contiguous arrays, a new signature). A
    kernel left out of the warm-up would compile inside a run, or inside a service request
    (about 20 s for all)."""
    from telldrive.driving.scene import build_scene
    from telldrive.driving.vector import step_group
    from telldrive.driving.warm import warm_kernels

    warm_kernels(steps=5)
    warmed = _signatures()
    assert sum(n > 0 for n in warmed.values()) > 20  # (helpers called only inside kernels: 0)
    rng = np.random.default_rng(17)
    for scenario in ("intersection", "merge", "highway"):
        for n in (3, 1):
            envs = [make_env(scenario, {"simulation": "batched"}) for _ in range(n)]
            for k, env in enumerate(envs):
                env.reset(seed=400 + k)
            for _ in range(15):
                results = step_group(envs, [int(a) for a in rng.integers(0, 5, size=n)], True)
                for env, r in zip(envs, results, strict=True):
                    build_scene(env.unwrapped)
                    if r[2] or r[3]:
                        env.reset()
            if n == 1:  # the traffic gone (the intersection removes vehicles that exit)
                env = envs[0]
                env.reset(seed=450)
                env.unwrapped.road.vehicles = [env.unwrapped.vehicle]
                for _ in range(2):
                    step_group(envs, [1], True)
                    build_scene(env.unwrapped)
            for env in envs:
                env.close()
    new = {k: v - warmed[k] for k, v in _signatures().items() if v != warmed[k]}
    assert not new, f"compiled after the warm-up: {new}"


def test_telldrive_kernels_says_whether_they_run() -> None:
    """`telldrive kernels` reports the kernels on with the dot variant, or off with the reason."""
    env = {**os.environ, "TELLDRIVE_KERNEL": "0"}
    cmd = [sys.executable, "-m", "telldrive.cli", "kernels"]
    out = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "kernels: off (TELLDRIVE_KERNEL=0); the numpy code runs"
