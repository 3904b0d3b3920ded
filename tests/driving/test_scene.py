"""The Scene: JSON, conflicts and TTCP from a live env, the feature vector and the text."""

import json

import numpy as np
import pytest

from telldrive.driving import (
    FEATURE_DIM,
    action_index,
    describe_scene,
    make_env,
    scene_features,
    scene_from_env,
)
from telldrive.schemas import SCENARIOS, Scene


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_scene_is_strict_json_and_round_trips(scenario: str) -> None:
    env = make_env(scenario)
    env.reset(seed=1)
    scene = scene_from_env(env)
    text = scene.model_dump_json()
    json.loads(text)  # strict JSON: no NaN / Infinity
    assert "Infinity" not in text and "NaN" not in text
    assert Scene.model_validate_json(text) == scene
    assert scene.scenario == scenario
    assert scene.available_actions


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_features_have_fixed_length_and_are_finite(scenario: str) -> None:
    env = make_env(scenario)
    env.reset(seed=2)
    z = scene_features(scene_from_env(env))
    assert z.shape == (FEATURE_DIM,) and z.dtype == np.float32
    assert np.all(np.isfinite(z))


def test_scene_text_is_deterministic() -> None:
    texts = []
    for _ in range(2):
        env = make_env("intersection")
        env.reset(seed=4)
        texts.append(describe_scene(scene_from_env(env)))
    assert texts[0] == texts[1]
    assert "Available actions:" in texts[0] and "TTCP" in texts[0]


def test_intersection_crossing_traffic_gets_a_conflict_point() -> None:
    env = make_env("intersection")
    found = []
    for seed in range(3):
        env.reset(seed=seed)
        for _ in range(6):
            scene = scene_from_env(env)
            found += [
                v.conflict
                for v in scene.vehicles
                if v.conflict and v.conflict.kind == "crossing" and v.conflict.ttcp is not None
            ]
            _, _, term, trunc, _ = env.step(action_index(env, "slow_down"))
            if term or trunc:
                break
    assert found, "dense crossing traffic must produce crossing conflicts"
    c = found[0]
    assert c.ttcp == pytest.approx(max(c.ttcp_ego or 0, c.ttcp_other or 0))
    assert scene.geometry.conflict_zones is not None


def test_highway_leader_is_a_following_conflict_and_gaps_match() -> None:
    env = make_env("highway")
    for seed in range(10):  # find a start with a leader in the ego lane
        env.reset(seed=seed)
        scene = scene_from_env(env)
        current = next(g for g in scene.gaps if g.relation == "current")
        if current.gap_ahead is not None and current.gap_ahead < 80:
            break
    leaders = [v for v in scene.vehicles if v.conflict and v.conflict.kind == "following"]
    assert current.gap_ahead is not None and leaders
    nearest = min(leaders, key=lambda v: v.rel_x)
    assert nearest.conflict is not None
    assert nearest.conflict.ego_distance == pytest.approx(current.gap_ahead, abs=1.5)


def test_merge_scene_knows_the_acceleration_lane() -> None:
    env = make_env("merge")
    env.reset(seed=0)
    scene = scene_from_env(env)
    assert not scene.ego.on_main_road
    assert scene.ego.distance_to_lane_end == pytest.approx(310.0 - scene.ego.x)
    assert {g.relation for g in scene.gaps} == {"current", "left"}
