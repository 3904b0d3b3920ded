"""TTCP and Omega against hand-computed cases."""

import math

import pytest

from telldrive.driving import risk


def test_time_to_cover_constant_speed() -> None:
    assert risk.time_to_cover(10.0, 5.0) == pytest.approx(2.0)


def test_time_to_cover_accelerating_from_rest() -> None:
    # d = a t^2 / 2 -> t = sqrt(2 * 10 / 2)
    assert risk.time_to_cover(10.0, 0.0, accel=2.0) == pytest.approx(math.sqrt(10.0))


def test_time_to_cover_capped_at_speed_limit() -> None:
    # 1 s to reach 2 m/s covering 1 m, then 9 m at 2 m/s
    assert risk.time_to_cover(10.0, 0.0, accel=2.0, v_max=2.0) == pytest.approx(5.5)


def test_vehicle_that_stops_first_never_arrives() -> None:
    assert risk.time_to_cover(10.0, 2.0, accel=-1.0) == math.inf
    assert risk.time_to_cover(10.0, 0.0) == math.inf


def test_perpendicular_crossing_hand_computed() -> None:
    # Ego at the origin heading +x at 10 m/s; other 20 m ahead, 20 m to the side, heading +y.
    t = risk.ttcp_straight((0.0, 0.0), 0.0, 10.0, (20.0, -20.0), math.pi / 2, 10.0)
    assert t is not None and t.kind == "crossing"
    assert t.ttcp_ego == pytest.approx(2.0)
    assert t.ttcp_other == pytest.approx(2.0)
    assert t.tau == pytest.approx(2.0)
    assert t.delta_ttcp == pytest.approx(0.0)
    assert risk.danger_level(t.tau, t.delta_ttcp, t.kind) == "critical"


def test_rotation_projection_is_frame_independent() -> None:
    # The same geometry rotated by 90 degrees: ego heading +y, other heading -x.
    c = risk.straight_conflict((0.0, 0.0), math.pi / 2, (20.0, 20.0), math.pi)
    assert c is not None
    assert (c.x, c.y) == pytest.approx((0.0, 20.0))
    assert c.ego_distance == pytest.approx(20.0)
    assert c.other_distance == pytest.approx(20.0)


def test_delta_ttcp_sign_is_other_minus_ego() -> None:
    # Other needs 4 s (40 m at 10 m/s), ego 2 s: the ego vehicle gets there first.
    t = risk.ttcp_straight((0.0, 0.0), 0.0, 10.0, (20.0, -40.0), math.pi / 2, 10.0)
    assert t is not None
    assert t.delta_ttcp == pytest.approx(2.0)
    assert t.tau == pytest.approx(4.0)


def test_parallel_lanes_never_conflict() -> None:
    assert risk.ttcp_straight((0.0, 0.0), 0.0, 30.0, (10.0, 4.0), 0.0, 10.0) is None


def test_following_leader_time_to_collision() -> None:
    # Leader 30 m ahead (centre to centre, 5 m cars -> 25 m gap), closing at 5 m/s.
    t = risk.ttcp_straight((0.0, 0.0), 0.0, 10.0, (30.0, 0.0), 0.0, 5.0)
    assert t is not None and t.kind == "following"
    assert t.tau == pytest.approx(5.0)
    assert t.delta_ttcp == pytest.approx(-2.5)


def test_faster_leader_is_no_conflict() -> None:
    t = risk.ttcp_straight((0.0, 0.0), 0.0, 10.0, (30.0, 0.0), 0.0, 15.0)
    assert t is not None and t.tau == math.inf
    assert risk.danger_level(t.tau, t.delta_ttcp, t.kind) == "none"


def test_vehicle_behind_closing_in() -> None:
    t = risk.ttcp_straight((0.0, 0.0), 0.0, 10.0, (-20.0, 0.0), 0.0, 15.0)
    assert t is not None and t.kind == "behind"
    assert t.tau == pytest.approx(3.0)  # 15 m gap, 5 m/s closing
    assert t.delta_ttcp == pytest.approx(1.0)


def test_stopped_vehicle_before_the_point_gives_inf_not_nan() -> None:
    t = risk.ttcp_straight((0.0, 0.0), 0.0, 10.0, (20.0, -20.0), math.pi / 2, 0.0)
    assert t is not None
    assert t.tau == math.inf and t.ttcp_other == math.inf
    assert not math.isnan(t.delta_ttcp)


def test_stopped_ego_never_arrives() -> None:
    t = risk.ttcp_straight((0.0, 0.0), 0.0, 0.0, (20.0, -20.0), math.pi / 2, 10.0)
    assert t is not None and t.ttcp_ego == math.inf and t.tau == math.inf


def test_passed_conflict_point_is_no_conflict() -> None:
    # The other vehicle crossed the ego path 10 m ago and drives away from it.
    t = risk.ttcp_straight((0.0, 0.0), 0.0, 10.0, (20.0, 10.0), math.pi / 2, 10.0)
    assert t is not None and t.tau == math.inf


def test_omega() -> None:
    assert risk.omega(2.0, False) == pytest.approx(0.5)
    assert risk.omega(math.inf, False) == 0.0
    assert risk.omega(math.inf, True, beta=10.0) == 10.0
    assert risk.omega(0.5, True, beta=1.0) == pytest.approx(2.0)
    assert math.isfinite(risk.omega(0.0, False))


def test_tau_min_of_nothing_is_inf() -> None:
    assert risk.tau_min([]) == math.inf
    assert risk.tau_min([3.0, 1.5, math.inf]) == 1.5
