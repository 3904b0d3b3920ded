"""scene_to_observation against the env's own Kinematics observation, in live states."""

from __future__ import annotations

import numpy as np
import pytest

from telldrive.driving import action_index, make_env, scene_from_env
from telldrive.driving.observation import MERGE_OBSTACLE, scene_to_observation
from telldrive.teachers import RuleTeacher


@pytest.mark.parametrize("scenario", ["intersection", "merge", "highway"])
def test_scene_observation_matches_the_env_observation(scenario: str) -> None:
    env = make_env(scenario, seed=3)
    obs, _ = env.reset()
    teacher = RuleTeacher()
    rows = matched = 0
    for _ in range(6):
        scene = scene_from_env(env)
        mine = scene_to_observation(scene)
        assert mine.shape == obs.shape and mine.dtype == np.float32
        assert np.allclose(mine[0], obs[0], atol=1e-5)  # the ego row, exactly
        for row in mine[1:]:
            if row[0] == 0:
                assert not row.any()
                continue
            rows += 1
            matched += bool(np.abs(obs[1:] - row).max(axis=1).min() < 1e-4)
        obs, _, terminated, truncated, _ = env.step(
            action_index(env, teacher.advise_one(scene).action)
        )
        if terminated or truncated:
            break
    # Documented differences (observation.py): sort order on curves, the 120 m scene radius.
    assert rows > 10 and matched >= 0.9 * rows, (matched, rows)


def test_the_merge_obstacle_is_where_the_road_puts_it() -> None:
    env = make_env("merge", seed=0)
    env.reset()
    (obstacle,) = env.unwrapped.road.objects
    assert tuple(obstacle.position) == MERGE_OBSTACLE


def test_first_state_of_an_intersection_episode_is_reproduced_exactly() -> None:
    env = make_env("intersection", seed=1)
    obs, _ = env.reset()
    assert np.allclose(scene_to_observation(scene_from_env(env)), obs, atol=1e-5)


@pytest.mark.parametrize("scenario", ["intersection", "merge", "highway"])
def test_ego_state_rows_are_the_same_from_the_env_and_from_a_scene(scenario: str) -> None:
    from telldrive.driving.observation import EGO_ROWS, observation_shape

    env = make_env(scenario, {"ego_state": True}, seed=4)
    obs, _ = env.reset()
    shape = observation_shape(scenario, ego_state=True)
    assert env.observation_space.shape == obs.shape == shape == (10 + len(EGO_ROWS), 7)
    teacher = RuleTeacher()
    seen = set()
    for _ in range(8):
        scene = scene_from_env(env)
        mine = scene_to_observation(scene, ego_state=True)
        assert np.array_equal(mine[10:], obs[10:])  # the same function on the same Scene
        assert np.all(np.abs(obs) <= 1.0)
        seen |= {EGO_ROWS[k] for k in range(len(EGO_ROWS)) if obs[10 + k, 0] == 1.0}
        obs, _, terminated, truncated, _ = env.step(
            action_index(env, teacher.advise_one(scene).action)
        )
        if terminated or truncated:
            break
    assert "ego" in seen and len(seen) >= 2, seen  # some conflict or gap rows are filled


def test_the_ego_row_carries_the_set_point_and_the_distance_to_the_junction() -> None:
    env = make_env("intersection", {"ego_state": True}, seed=1)
    obs, _ = env.reset()
    scene = scene_from_env(env)
    ego = obs[10]
    speeds = scene.ego.target_speeds
    expected = (scene.ego.target_speed - min(speeds)) / (max(speeds) - min(speeds)) * 2 - 1
    assert ego[1] == pytest.approx(expected)
    assert ego[3] == pytest.approx(min(scene.ego.distance_to_junction / 50.0, 1.0), abs=1e-6)
    obs, *_ = env.step(action_index(env, "slow_down"))
    assert obs[10, 1] < ego[1]  # a lower set-point after slowing down


def test_with_the_ego_state_the_observation_scene_is_reused_and_never_stale() -> None:
    from telldrive.driving.scene import build_scene

    env = make_env("intersection", {"ego_state": True}, seed=5)
    env.reset()
    first = scene_from_env(env)
    assert scene_from_env(env) is first  # built once, for the observation
    assert first == build_scene(env)
    env.step(action_index(env, "cruise"))
    after = scene_from_env(env)
    assert after is not first and after == build_scene(env) and after.time > first.time
    env.reset(seed=6)
    assert scene_from_env(env).time == 0.0 and scene_from_env(env) == build_scene(env)
