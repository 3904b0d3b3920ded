"""The three scenarios: gymnasium API, determinism, actions, success, config validation."""

import re

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from telldrive.driving import (
    ConfigError,
    action_index,
    action_names,
    env_id,
    make_env,
    scene_from_env,
)
from telldrive.driving.actions import available_action_names
from telldrive.schemas import ACTIONS, SCENARIOS


@pytest.mark.parametrize("simulation", ["fast", "batched"])
@pytest.mark.parametrize("scenario", SCENARIOS)
def test_check_env_passes(scenario: str, simulation: str) -> None:
    check_env(make_env(scenario, {"simulation": simulation}).unwrapped, skip_render_check=True)


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_registered_ids(scenario: str) -> None:
    assert env_id(scenario) in gym.registry


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_same_seed_same_episode(scenario: str) -> None:
    a, b = make_env(scenario), make_env(scenario)
    oa, _ = a.reset(seed=7)
    ob, _ = b.reset(seed=7)
    np.testing.assert_array_equal(oa, ob)
    rng = np.random.default_rng(0)
    for _ in range(5):
        act = int(rng.integers(5))
        ra, rb = a.step(act), b.step(act)
        np.testing.assert_array_equal(ra[0], rb[0])
        assert ra[1:4] == rb[1:4]
        if ra[2] or ra[3]:
            break


def test_different_seeds_differ() -> None:
    env = make_env("highway")
    o1, _ = env.reset(seed=1)
    o2, _ = env.reset(seed=2)
    assert not np.array_equal(o1, o2)


def test_seed_argument_replays_the_first_episode() -> None:
    o1, _ = make_env("merge", seed=3).reset()
    o2, _ = make_env("merge", seed=3).reset()
    np.testing.assert_array_equal(o1, o2)


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_five_paper_actions_mapped_from_the_env(scenario: str) -> None:
    env = make_env(scenario)
    env.reset(seed=0)
    assert sorted(action_names(env)) == sorted(ACTIONS)
    assert env.action_space.n == 5
    meta = env.unwrapped.action_type.actions
    assert meta[action_index(env, "slow_down")] == "SLOWER"
    assert meta[action_index(env, "turn_left")] == "LANE_LEFT"


def test_unknown_action_name_is_rejected() -> None:
    env = make_env("highway")
    with pytest.raises(ValueError, match="unknown action 'brake'"):
        action_index(env, "brake")


def test_no_lane_changes_at_the_intersection() -> None:
    env = make_env("intersection")
    env.reset(seed=0)
    names = available_action_names(env)
    assert "turn_left" not in names and "turn_right" not in names
    assert "cruise" in names


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_info_reports_success_crash_speed(scenario: str) -> None:
    env = make_env(scenario)
    env.reset(seed=0)
    _, _, _, _, info = env.step(action_index(env, "cruise"))
    assert {"success", "crashed", "speed", "rewards"} <= set(info)
    assert isinstance(info["success"], bool) and isinstance(info["crashed"], bool)


def test_merge_ego_starts_on_the_ramp_and_must_merge() -> None:
    env = make_env("merge")
    env.reset(seed=0)
    assert env.unwrapped.vehicle.lane_index[:2] == ("j", "k")
    done, info = False, {}
    while not done:  # never merging: the acceleration lane ends at a barrier
        _, _, term, trunc, info = env.step(action_index(env, "cruise"))
        done = term or trunc
    assert not info["success"]


def test_highway_uses_four_lanes_and_configured_traffic() -> None:
    env = make_env("highway", {"vehicles_count": 7})
    env.reset(seed=0)
    assert len(env.unwrapped.road.network.graph["0"]["1"]) == 4
    assert len(env.unwrapped.road.vehicles) == 8


def test_driver_profiles_and_abnormal_share() -> None:
    env = make_env("highway", {"traffic": {"abnormal_share": 1.0}})
    env.reset(seed=0)
    others = env.unwrapped.road.vehicles[1:]
    assert all(v.abnormal for v in others)
    env = make_env("highway", {"traffic": {"abnormal_share": 0.0}})
    env.reset(seed=0)
    others = env.unwrapped.road.vehicles[1:]
    assert not any(v.abnormal for v in others)
    assert {v.profile for v in others} <= {"conservative", "standard", "aggressive"}
    assert len({v.profile for v in others}) > 1


def test_observation_shape_and_normalization() -> None:
    env = make_env("intersection")
    obs, _ = env.reset(seed=0)
    assert obs.shape == (18, 7)  # 10 Kinematics rows, then the 8 ego-state rows
    assert np.all(np.abs(obs) <= 1.0)
    assert env.observation_space.shape == (18, 7)
    plain = make_env("intersection", {"ego_state": False})
    plain_obs, _ = plain.reset(seed=0)
    assert plain_obs.shape == (10, 7) and np.allclose(plain_obs, obs[:10])
    env = make_env("intersection", {"observation": {"vehicles_count": 5}, "ego_state": False})
    obs, _ = env.reset(seed=0)
    assert obs.shape == (5, 7)  # a partial override keeps the other observation keys


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"durationx": 3}, "unknown config key 'durationx'"),
        ({"duration": "long"}, "config key 'duration' must be int"),
        ({"observation": {"vehicle_count": 3}}, "unknown config key 'observation.vehicle_count'"),
        ({"traffic": {"mean_speed": -1}}, "traffic.mean_speed"),
        ({"traffic": {"colour": "red"}}, "traffic.colour"),
        ({"ego_policy": "autopilot"}, "ego_policy"),
        ({"offroad_terminal": 1}, "must be bool"),
        # Values, not only keys and types (these were tracebacks from deep inside highway-env):
        ({"observation": {"type": "OccupancyGrid"}}, "'observation.type' must be 'Kinematics'"),
        ({"observation": {"type": "GrayscaleObservation"}}, "'observation.type'"),
        ({"action": {"type": "ContinuousAction"}}, "'action.type' must be 'DiscreteMetaAction'"),
        ({"duration": -3}, "'duration' must be in [1, 3600]"),
        ({"duration": 2.5}, "'duration' must be a whole number"),
        ({"observation": {"vehicles_count": 0}}, "'observation.vehicles_count' must be in"),
        # highway-env would observe every vehicle (a count of 0 others means all of them)
        ({"observation": {"vehicles_count": 1}}, "'observation.vehicles_count' must be in [2,"),
        ({"simulation": "gpu"}, "'simulation' must be 'fast' or 'stock'"),
        ({"spawn_probability": 2}, "'spawn_probability' must be in [0, 1]"),
        ({"reward_speed_range": [9, 7]}, "'reward_speed_range' must be a non-empty, increasing"),
        ({"action": {"target_speeds": []}}, "'action.target_speeds'"),
    ],
)
def test_bad_config_is_rejected_naming_the_key(overrides: dict, message: str) -> None:
    with pytest.raises(ConfigError, match=re.escape(message)):
        make_env("intersection", overrides)


def test_the_config_choices_of_simulation_are_the_simulators() -> None:
    from telldrive.driving import fast
    from telldrive.driving.config import CHOICES

    assert CHOICES["simulation"] == fast.SIMULATIONS


def test_unknown_scenario() -> None:
    with pytest.raises(ConfigError, match="unknown scenario 'roundabout'"):
        make_env("roundabout")


def test_idm_ego_drives_itself() -> None:
    env = make_env("highway", {"ego_policy": "idm"})
    env.reset(seed=0)
    x0 = float(env.unwrapped.vehicle.position[0])
    env.step(0)
    assert env.unwrapped.vehicle.position[0] > x0
    assert scene_from_env(env).available_actions == ["cruise"]
