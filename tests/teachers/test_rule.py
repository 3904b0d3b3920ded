"""The rule-based expert: decisions on hand-made scenes, a valid Advice, and real driving."""

import pytest

from telldrive.driving import action_index, make_env, scene_from_env
from telldrive.schemas import ACTIONS, Conflict, Scene, VehicleState
from telldrive.teachers import RuleTeacher, Teacher


def highway_scene(vehicles: list[VehicleState] | None = None, **ego: object) -> Scene:
    base = {
        "scenario": "highway",
        "time": 0.0,
        "ego": {
            "lane": "0>1:1",
            "lane_id": 1,
            "x": 0.0,
            "y": 4.0,
            "vx": 20.0,
            "vy": 0.0,
            "speed": 20.0,
            "heading": 0.0,
            "acceleration": 0.0,
            "target_speed": 20.0,
            "target_speeds": [10.0, 15.0, 20.0, 25.0, 30.0],
            "route": ["0>1:1"],
            "distance_to_goal": None,
            "on_main_road": True,
            "crashed": False,
            **ego,
        },
        "vehicles": vehicles or [],
        "gaps": [
            {
                "relation": "current",
                "lane": "0>1:1",
                "lane_id": 1,
                "gap_ahead": None,
                "speed_ahead": None,
                "gap_behind": None,
                "speed_behind": None,
            }
        ],
        "available_actions": ["cruise", "speed_up", "slow_down"],
        "geometry": {
            "description": "test",
            "lanes_count": 4,
            "speed_limit": 30.0,
            "goal": "test",
            "conflict_zones": [],
        },
        "tau_min": None,
    }
    return Scene.model_validate(base)


def vehicle(kind: str, ego_d: float, other_d: float, speed: float) -> VehicleState:
    return VehicleState(
        id=1,
        lane="0>1:1",
        lane_id=1,
        x=ego_d,
        y=4.0,
        rel_x=ego_d,
        rel_y=0.0,
        vx=speed,
        vy=0.0,
        speed=speed,
        heading=0.0,
        length=5.0,
        profile="standard",
        destination=None,
        conflict=Conflict(
            kind=kind,  # type: ignore[arg-type]
            x=ego_d,
            y=4.0,
            ego_distance=ego_d,
            other_distance=other_d,
            ttcp_ego=1.0,
            ttcp_other=1.0,
            ttcp=1.0,
            delta_ttcp=0.0,
            danger="critical",
        ),
    )


def crossing_scene(ego_d: float, other_d: float) -> Scene:
    """The ego vehicle at 9 m/s, the top of the intersection's set-points, ``ego_d`` m from a
    conflict point that a crossing vehicle, also at 9 m/s, is ``other_d`` m from."""
    return highway_scene(
        [vehicle("crossing", ego_d, other_d, 9.0)],
        speed=9.0,
        target_speed=9.0,
        target_speeds=[0.0, 4.5, 9.0],
    )


def test_rule_teacher_implements_the_protocol() -> None:
    assert isinstance(RuleTeacher(), Teacher)


def test_free_road_speeds_up() -> None:
    advice = RuleTeacher().advise_one(highway_scene())
    assert advice.action == "speed_up"
    assert advice.source == "rule"


def test_stopped_vehicle_close_ahead_brakes() -> None:
    scene = highway_scene([vehicle("following", 25.0, 0.0, 0.0)])
    assert RuleTeacher().advise_one(scene).action == "slow_down"


def test_crossing_vehicle_arriving_together_is_yielded_to() -> None:
    # Both 15 m from the conflict point at 9 m/s: arriving together, too close to wait.
    scene = crossing_scene(15.0, 15.0)
    advice = RuleTeacher().advise_one(scene)
    assert advice.action == "slow_down"
    assert "crossing" in advice.reasoning


def test_advice_is_a_distribution_over_available_actions() -> None:
    scene = highway_scene([vehicle("following", 40.0, 0.0, 15.0)])
    advice = RuleTeacher().advise_one(scene)
    assert sum(advice.probabilities.values()) == pytest.approx(1.0)
    assert set(advice.probabilities) == set(ACTIONS)
    for name in ("turn_left", "turn_right"):
        assert advice.probabilities[name] == 0.0
    assert advice.probabilities[advice.action] == max(advice.probabilities.values())
    assert advice.reasoning.startswith("1. Collision severity")
    assert "Decision:" in advice.reasoning


def test_batch_advice_keeps_order() -> None:
    scenes = [highway_scene(), highway_scene([vehicle("following", 25.0, 0.0, 0.0)])]
    assert [a.action for a in RuleTeacher().advise(scenes)] == ["speed_up", "slow_down"]


@pytest.mark.parametrize("scenario", ["merge", "highway"])
def test_rule_teacher_drives_an_episode_without_crashing(scenario: str) -> None:
    env = make_env(scenario, {"duration": 10} if scenario == "highway" else None)
    teacher = RuleTeacher()
    env.reset(seed=0)
    done, info = False, {}
    while not done:
        advice = teacher.advise_one(scene_from_env(env))
        _, _, term, trunc, info = env.step(action_index(env, advice.action))
        done = term or trunc
    assert not info["crashed"]
    if scenario == "merge":
        assert info["success"]


def test_far_conflict_is_approached_while_it_can_still_stop() -> None:
    # 30 m away: keep going now, braking at the next step still stops before the zone.
    scene = crossing_scene(30.0, 30.0)
    assert RuleTeacher().advise_one(scene).action != "slow_down"


def test_regression_no_speeding_past_a_slow_leader_in_the_next_lane() -> None:
    # highway seed 59: passing at 30 m/s a 16.6 m/s vehicle 20 m ahead in the next lane ended in
    # its cut-in. The teacher must not speed up past it.
    scene = highway_scene(speed=25.0, target_speed=25.0)
    left = {
        "relation": "left",
        "lane": "0>1:0",
        "lane_id": 0,
        "gap_ahead": 20.0,
        "speed_ahead": 15.0,
        "gap_behind": None,
        "speed_behind": None,
    }
    data = scene.model_dump()
    data["gaps"].append(left)
    advice = RuleTeacher().advise_one(Scene.model_validate(data))
    assert advice.action == "slow_down"


def test_a_scene_offering_only_an_unassessed_lane_change_gets_a_valid_advice() -> None:
    """Regression: a merge Scene with ``available_actions: ["turn_right"]`` and no gap for it made
    ``advise_one`` take ``max()`` of nothing (a 500 from the teacher service)."""
    scene = highway_scene().model_copy(
        update={"scenario": "merge", "available_actions": ["turn_right"], "gaps": []}
    )
    advice = RuleTeacher().advise_one(scene)
    assert advice.action == "turn_right"
    assert advice.probabilities["turn_right"] == pytest.approx(1.0)
    assert "the only choice left" in advice.reasoning and "Decision: turn_right" in advice.reasoning


@pytest.mark.parametrize("only", list(ACTIONS))
def test_every_single_available_action_is_what_the_teacher_picks(only: str) -> None:
    scene = highway_scene().model_copy(update={"available_actions": [only], "gaps": []})
    assert RuleTeacher().advise_one(scene).action == only


def test_a_scene_with_absurd_numbers_is_refused_naming_the_field() -> None:
    body = highway_scene().model_dump(mode="json")
    body["ego"]["speed"] = 1e300
    with pytest.raises(ValueError, match=r"ego\.speed\n  Input should be less than or equal to 1"):
        Scene.model_validate(body)


def test_huge_but_finite_times_are_advised_on() -> None:
    """TTCP is only required finite (a slow approach takes arbitrarily long): the rule teacher
    reasons over any such time without overflowing."""
    base = highway_scene()
    conflict = Conflict(
        kind="following", x=30.0, y=4.0, ego_distance=30.0, other_distance=0.0,
        ttcp_ego=1e300, ttcp_other=0.0, ttcp=1e300, delta_ttcp=-1e300, danger="none",
    )  # fmt: skip
    other = base.ego.model_dump() | {"id": 1, "x": 30.0, "rel_x": 30.0, "rel_y": 0.0}
    for k in (
        "acceleration",
        "target_speed",
        "target_speeds",
        "route",
        "distance_to_goal",
        "distance_to_junction",
        "distance_to_lane_end",
        "on_main_road",
        "crashed",
    ):
        other.pop(k)  # fmt: skip
    vehicle = VehicleState(
        **other, length=5.0, profile="standard", destination=None, conflict=conflict
    )
    scene = base.model_copy(update={"vehicles": [vehicle], "tau_min": 1e300})
    advice = RuleTeacher().advise_one(scene)
    assert advice.action in scene.available_actions
