"""The training-layout observation rebuilt from a Scene, for clients that send scenes.

The student is trained on highway-env's Kinematics observation (``envs._observation``):
``vehicles_count`` rows of presence, x, y, vx, vy, cos_h, sin_h; row 0 is the ego vehicle in
absolute coordinates, the others relative to it (``absolute=False``), nearest first
(``order="sorted"``, ``see_behind=True``), each feature scaled from its ``features_range`` to
[-1, 1] and clipped; missing rows are zeros.

A Scene carries the same quantities, with three known differences (tests measure them):

- highway-env sorts by the distance along the ego vehicle's *lane*; here by the longitudinal
  offset in the ego frame (``rel_x``). Identical on straight lanes when the ego vehicle is
  aligned with its lane; on the intersection's curves the order of two vehicles at similar
  distance can swap.
- a Scene lists vehicles within ``SCENE_RADIUS`` (120 m); highway-env perceives up to 200 m.
  With normalization ranges of 100-150 m such far vehicles are clipped to +-1 anyway.
- obstacles are not in a Scene: the merge scenario's one static obstacle (the end of the
  acceleration lane) is added from the road's fixed geometry, as highway-env does.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from telldrive.schemas import Scene

FEATURES = ("presence", "x", "y", "vx", "vy", "cos_h", "sin_h")
#: Stock MergeEnv: an Obstacle ends the acceleration lane b>c:2 at this point [m].
MERGE_OBSTACLE = (310.0, 8.0)
#: highway-env observes objects ahead of -2 vehicle lengths only (``Road.close_objects_to``).
OBSTACLE_BEHIND = -10.0  # [m]


@lru_cache(maxsize=8)
def _layout(scenario: str) -> tuple[int, tuple[tuple[float, float] | None, ...]]:
    """Rows, and the (low, high) range of each feature (None: not normalized)."""
    from telldrive.driving import default_config

    cfg = default_config(scenario)["observation"]
    if tuple(cfg["features"]) != FEATURES or cfg.get("absolute", False):
        raise ValueError(f"scenario {scenario!r} does not use the Kinematics layout {FEATURES}")
    ranges = cfg["features_range"]
    return int(cfg["vehicles_count"]), tuple(
        (float(ranges[f][0]), float(ranges[f][1])) if f in ranges else None for f in FEATURES
    )


def observation_shape(scenario: str) -> tuple[int, int]:
    return _layout(scenario)[0], len(FEATURES)


def scene_to_observation(scene: Scene) -> np.ndarray:
    """The float32 [vehicles_count, 7] observation a policy trained on the scenario expects."""
    rows, ranges = _layout(scene.scenario)
    ego = scene.ego
    obs = np.zeros((rows, len(FEATURES)), dtype=np.float64)
    obs[0] = (1.0, ego.x, ego.y, ego.vx, ego.vy, math.cos(ego.heading), math.sin(ego.heading))
    others: list[tuple[float, tuple[float, ...]]] = []
    for v in scene.vehicles:
        others.append(
            (
                abs(v.rel_x),
                (
                    1.0,
                    v.x - ego.x,
                    v.y - ego.y,
                    v.vx - ego.vx,
                    v.vy - ego.vy,
                    math.cos(v.heading),
                    math.sin(v.heading),
                ),
            )
        )
    if scene.scenario == "merge":
        dx, dy = MERGE_OBSTACLE[0] - ego.x, MERGE_OBSTACLE[1] - ego.y
        if dx > OBSTACLE_BEHIND:
            others.append((abs(dx), (1.0, dx, dy, -ego.vx, -ego.vy, 1.0, 0.0)))
    others.sort(key=lambda item: item[0])  # stable: the Scene's own order breaks ties
    for k, (_, row) in enumerate(others[: rows - 1], start=1):
        obs[k] = row
    n = 1 + min(len(others), rows - 1)
    for col, span in enumerate(ranges):
        if span is not None:
            lo, hi = span
            obs[:n, col] = np.clip(-1.0 + (obs[:n, col] - lo) * 2.0 / (hi - lo), -1.0, 1.0)
    return obs.astype(np.float32)
