"""Vehicle hot paths with less numpy overhead and the same arithmetic.

- Upstream clips Python scalars with ``np.clip`` (about 6 µs a call, six calls per vehicle and
  simulation step); comparisons give the same values.
- Lane coordinates (``steering_control``, ``follow_road``, ``lane_distance_to``) come from the
  road's per-round arrays while the vehicles decide (``FastRoad.act``), bit-equal to
  ``lane.local_coordinates``.
- ``on_state_update`` (closest-lane search after each step) is deferred to one batch in
  ``FastRoad.step``.

Every other operation, numpy's own ``arcsin``/``arctan``/``tan``/``power`` included (they
differ from ``math``'s in the last bit), is kept as upstream evaluates it.

Vehicles are switched to these classes in place by ``FastRoad.act`` (``promote``), only where
the vehicle's class uses upstream's implementation of the overridden methods.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from highway_env import utils
from highway_env.vehicle.behavior import IDMVehicle
from highway_env.vehicle.controller import ControlledVehicle
from highway_env.vehicle.kinematics import Vehicle
from highway_env.vehicle.objects import RoadObject

_QUARTER_PI = np.pi / 4


def clip(x: Any, low: Any, high: Any) -> Any:
    """``np.clip`` of a scalar, without the ufunc machinery (NaN passes through, as there)."""
    if x < low:
        x = low
    if x > high:
        x = high
    return x


def _local(road: Any, lane: Any, obj: Any) -> Any:
    """``lane.local_coordinates(obj.position)``; from the road's per-round arrays while the
    vehicles decide (``FastRoad.act``: nothing moves meanwhile), else upstream's."""
    view = getattr(road, "_act_view", None)
    if view is not None:
        coords = view.local(lane, obj)
        if coords is not None:
            return coords
    return lane.local_coordinates(obj.position)


class FastControlledMixin:
    """``ControlledVehicle`` hot paths: steering, road following, lane distance, lane update."""

    road: Any
    position: np.ndarray
    speed: float
    heading: float
    TAU_PURSUIT: float
    KP_LATERAL: float
    KP_HEADING: float
    LENGTH: float
    MAX_STEERING_ANGLE: float

    def on_state_update(self) -> None:
        road = self.road
        if road and getattr(road, "_pending_lanes", None) is not None and not road.record_history:
            road._pending_lanes.append(self)  # FastRoad.step sets lane_index and lane
            return
        Vehicle.on_state_update(self)

    def follow_road(self) -> None:
        """``ControlledVehicle.follow_road`` (with ``AbstractLane.after_end`` inlined)."""
        me: Any = self
        lane = self.road.network.get_lane(me.target_lane_index)
        longitudinal = _local(self.road, lane, self)[0]
        if longitudinal > lane.length - lane.VEHICLE_LENGTH / 2:
            me.target_lane_index = self.road.network.next_lane(
                me.target_lane_index,
                route=me.route,
                position=self.position,
                np_random=self.road.np_random,
            )

    def lane_distance_to(self, other: Any, lane: Any = None) -> float:
        if not other:
            return np.nan
        if not lane:
            lane = getattr(self, "lane", None)
        return _local(self.road, lane, other)[0] - _local(self.road, lane, self)[0]

    def steering_control(self, target_lane_index: Any) -> float:
        target_lane = self.road.network.get_lane(target_lane_index)
        lane_coords = _local(self.road, target_lane, self)
        lane_next_coords = lane_coords[0] + self.speed * self.TAU_PURSUIT
        lane_future_heading = target_lane.heading_at(lane_next_coords)
        lateral_speed_command = -self.KP_LATERAL * lane_coords[1]
        heading_command = np.arcsin(clip(lateral_speed_command / utils.not_zero(self.speed), -1, 1))
        heading_ref = lane_future_heading + clip(heading_command, -_QUARTER_PI, _QUARTER_PI)
        heading_rate_command = self.KP_HEADING * utils.wrap_to_pi(heading_ref - self.heading)
        slip_angle = np.arcsin(
            clip(self.LENGTH / 2 / utils.not_zero(self.speed) * heading_rate_command, -1, 1)
        )
        steering_angle = np.arctan(2 * np.tan(slip_angle))
        steering_angle = clip(steering_angle, -self.MAX_STEERING_ANGLE, self.MAX_STEERING_ANGLE)
        return float(steering_angle)


class FastIDMMixin(FastControlledMixin):
    """``IDMVehicle.act`` and ``acceleration`` with scalar clipping."""

    crashed: bool
    enable_lane_change: bool
    lane_index: Any
    target_lane_index: Any
    COMFORT_ACC_MAX: float
    DELTA: float
    ACC_MAX: float

    def act(self, action: dict | str | None = None) -> None:
        if self.crashed:
            return
        me: Any = self
        command: dict[str, Any] = {}
        me.follow_road()
        if self.enable_lane_change:
            me.change_lane_policy()
        command["steering"] = clip(
            self.steering_control(self.target_lane_index),
            -self.MAX_STEERING_ANGLE,
            self.MAX_STEERING_ANGLE,
        )
        front_vehicle, rear_vehicle = self.road.neighbour_vehicles(self, self.lane_index)
        command["acceleration"] = self.acceleration(
            ego_vehicle=self, front_vehicle=front_vehicle, rear_vehicle=rear_vehicle
        )
        if self.lane_index != self.target_lane_index:
            front_vehicle, rear_vehicle = self.road.neighbour_vehicles(self, self.target_lane_index)
            target_idm_acceleration = self.acceleration(
                ego_vehicle=self, front_vehicle=front_vehicle, rear_vehicle=rear_vehicle
            )
            command["acceleration"] = min(command["acceleration"], target_idm_acceleration)
        command["acceleration"] = clip(command["acceleration"], -self.ACC_MAX, self.ACC_MAX)
        Vehicle.act(me, command)

    def acceleration(
        self,
        ego_vehicle: Any,
        front_vehicle: Any = None,
        rear_vehicle: Any = None,
    ) -> float:
        if not ego_vehicle or not isinstance(ego_vehicle, Vehicle):
            return 0
        ego_target_speed = getattr(ego_vehicle, "target_speed", 0)
        if ego_vehicle.lane and ego_vehicle.lane.speed_limit is not None:
            ego_target_speed = clip(ego_target_speed, 0, ego_vehicle.lane.speed_limit)
        acceleration = self.COMFORT_ACC_MAX * (
            1
            - np.power(
                max(ego_vehicle.speed, 0) / abs(utils.not_zero(ego_target_speed)),
                self.DELTA,
            )
        )
        if front_vehicle:
            d = ego_vehicle.lane_distance_to(front_vehicle)
            me: Any = self
            acceleration -= self.COMFORT_ACC_MAX * np.power(
                me.desired_gap(ego_vehicle, front_vehicle) / utils.not_zero(d), 2
            )
        return acceleration


_FAST: dict[type, type | None] = {}


def _fast_class(cls: type) -> type | None:
    if cls in _FAST:
        return _FAST[cls]
    fast: type | None = None
    mixin: type | None = None
    steering_ok = (
        getattr(cls, "steering_control", None) is ControlledVehicle.steering_control
        and getattr(cls, "on_state_update", None) is Vehicle.on_state_update
        and getattr(cls, "follow_road", None) is ControlledVehicle.follow_road
        and getattr(cls, "lane_distance_to", None) is RoadObject.lane_distance_to
    )
    if (
        issubclass(cls, IDMVehicle)
        and steering_ok
        and getattr(cls, "act", None) is IDMVehicle.act
        and getattr(cls, "acceleration", None) is IDMVehicle.acceleration
    ):
        mixin = FastIDMMixin
    elif issubclass(cls, ControlledVehicle) and steering_ok:
        mixin = FastControlledMixin
    if mixin is not None:
        # Single inheritance with the methods copied in: CPython refuses ``__class__``
        # assignment to a class with an extra base.
        methods: dict[str, Any] = {}
        for holder in reversed(mixin.__mro__[:-1]):
            methods.update(
                {k: f for k, f in vars(holder).items() if callable(f) and not k.startswith("__")}
            )
        fast = type(cls.__name__, (cls,), {**methods, "__module__": cls.__module__})
        _FAST[fast] = fast
    _FAST[cls] = fast
    return fast


def promote(vehicles: list[Any]) -> None:
    """Switch vehicles of stock-behaving classes to their fast subclass, in place."""
    for v in vehicles:
        cls = type(v)
        fast = _FAST[cls] if cls in _FAST else _fast_class(cls)
        if fast is not None and fast is not cls:
            v.__class__ = fast
