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

With the env option ``ego_state`` (on by default, ``EGO_STATE_DEFAULT``; ``--env-config``
``{"ego_state": false}`` for the Kinematics rows alone) the observation also carries the paper's
second part of o_t, the state of the ego vehicle, as ``EGO_ROWS`` more rows of 7 features below
the Kinematics rows (``ego_rows``): its speed set-point and route progress, and its conflicts as
the teacher's risk module sees them (TTCP, gaps). The env and ``scene_to_observation`` compute
them with the same function from the same Scene.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from telldrive.schemas import Conflict, LaneGap, Scene, VehicleState

FEATURES = ("presence", "x", "y", "vx", "vy", "cos_h", "sin_h")
#: The env option ``ego_state`` when a config does not set it: the paper's o_t (M_t and the ego
#: state). Checkpoints from before it was the default carry their shape, which says which they
#: had (``telldrive.rl.checkpoint.read_meta``).
EGO_STATE_DEFAULT = True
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


def observation_shape(scenario: str, ego_state: bool = EGO_STATE_DEFAULT) -> tuple[int, int]:
    return _layout(scenario)[0] + (len(EGO_ROWS) if ego_state else 0), len(FEATURES)


def scene_to_observation(scene: Scene, ego_state: bool = EGO_STATE_DEFAULT) -> np.ndarray:
    """The float32 observation a policy trained on the scenario expects.

    [vehicles_count, 7]; with ``ego_state`` [vehicles_count + len(EGO_ROWS), 7].
    """
    kinematics = _kinematics(scene)
    if not ego_state:
        return kinematics
    return np.concatenate([kinematics, ego_rows(scene)])


def _kinematics(scene: Scene) -> np.ndarray:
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


#: The ego-state rows (``ego_state``), each of 7 features in [-1, 1]; absent items are zeros.
#:
#: - ``ego``: 1, speed set-point (lowest..highest reachable -> -1..1), (speed - set-point) / 5,
#:   distance to the junction (intersection) or to the end of the acceleration lane (merge,
#:   while on it) / 50 (1: none), on the main road (+1) or the ramp (-1), gap to the leader in
#:   the current lane / 50 (1: free), (leader speed - speed) / 10.
#: - ``crossing1..3``: crossing conflicts, lowest TTCP first: 1, ego and other path distance
#:   to the conflict point / 50, other speed / 10 - 1, ego and other time to the point / 5 - 1
#:   (never: 10 s), other length / 5 - 1.
#: - ``following`` / ``behind``: the nearest leader / follower on the ego path: 1, ego and other
#:   distance / 50, speed / 10 - 1, (speed - ego speed) / 10.
#: - ``left_gap`` / ``right_gap``: the lane next to the ego vehicle, if there is one: 1, gap
#:   ahead / 50 (1: free), (speed ahead - speed) / 10, gap behind / 50, (speed behind - speed)
#:   / 10.
EGO_ROWS = (
    "ego",
    "crossing1",
    "crossing2",
    "crossing3",
    "following",
    "behind",
    "left_gap",
    "right_gap",
)
_NEVER = 10.0  # [s] time to a conflict point that is never reached


def _c(x: float) -> float:
    return -1.0 if x < -1.0 else 1.0 if x > 1.0 else x


def ego_rows(scene: Scene) -> np.ndarray:
    """The float32 [len(EGO_ROWS), 7] ego-state rows of a Scene (see ``EGO_ROWS``)."""
    out = np.zeros((len(EGO_ROWS), len(FEATURES)), dtype=np.float32)
    e = scene.ego
    speeds = e.target_speeds or [e.target_speed]
    lo, hi = min(speeds), max(speeds)
    set_point = (e.target_speed - lo) / (hi - lo) * 2.0 - 1.0 if hi > lo else 0.0
    d = e.distance_to_junction if e.distance_to_junction is not None else e.distance_to_lane_end
    gaps: dict[str, LaneGap] = {g.relation: g for g in scene.gaps}
    cur = gaps.get("current")
    ahead = cur.gap_ahead if cur is not None else None
    lead_speed = cur.speed_ahead if cur is not None else None
    out[0] = (
        1.0,
        _c(set_point),
        _c((e.speed - e.target_speed) / 5.0),
        1.0 if d is None else _c(d / 50.0),
        1.0 if e.on_main_road else -1.0,
        1.0 if ahead is None else _c(ahead / 50.0),
        0.0 if lead_speed is None else _c((lead_speed - e.speed) / 10.0),
    )

    def conflicts(kind: str) -> list[tuple[VehicleState, Conflict]]:
        return [(v, v.conflict) for v in scene.vehicles if v.conflict and v.conflict.kind == kind]

    def row(v: VehicleState, c: Conflict, *tail: float) -> tuple[float, ...]:
        near = (1.0, _c(c.ego_distance / 50.0), _c(c.other_distance / 50.0))
        return (*near, _c(v.speed / 10.0 - 1.0), *tail)

    crossing = sorted(
        conflicts("crossing"),
        key=lambda vc: (math.inf if vc[1].ttcp is None else vc[1].ttcp, vc[1].ego_distance),
    )
    for k, (v, c) in enumerate(crossing[:3], start=1):
        out[k] = row(
            v,
            c,
            _c((_NEVER if c.ttcp_ego is None else c.ttcp_ego) / 5.0 - 1.0),
            _c((_NEVER if c.ttcp_other is None else c.ttcp_other) / 5.0 - 1.0),
            _c(v.length / 5.0 - 1.0),
        )
    for k, kind in ((4, "following"), (5, "behind")):
        near = conflicts(kind)
        if near:
            v, c = min(near, key=lambda vc: vc[1].ego_distance + vc[1].other_distance)
            out[k] = row(v, c, _c((v.speed - e.speed) / 10.0), 0.0, 0.0)
    for k, relation in ((6, "left"), (7, "right")):
        g = gaps.get(relation)
        if g is not None:
            out[k] = (
                1.0,
                1.0 if g.gap_ahead is None else _c(g.gap_ahead / 50.0),
                0.0 if g.speed_ahead is None else _c((g.speed_ahead - e.speed) / 10.0),
                1.0 if g.gap_behind is None else _c(g.gap_behind / 50.0),
                0.0 if g.speed_behind is None else _c((g.speed_behind - e.speed) / 10.0),
                0.0,
                0.0,
            )
    return out
