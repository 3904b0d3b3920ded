"""telldrive.driving.fast and telldrive.driving.batched reproduce highway-env 1.12.1 by
overriding or reimplementing some of its code and relying on the exact arithmetic of more: if any
of it changes, they must be re-checked (tests/driving/test_fast_equivalence.py) and these hashes
updated (issues 3 and 17).
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.metadata
import inspect

import pytest

HIGHWAY_ENV_VERSION = "1.12.1"

# "module:qualname" -> first 16 hex digits of the sha256 of inspect.getsource (of a property:
# its getter).
PINNED: dict[str, str] = {
    "highway_env.road.road:RoadNetwork.add_lane": "732825c97b52c12c",
    "highway_env.road.road:RoadNetwork.get_lane": "c5ab3a9028b9d5d4",
    "highway_env.road.road:RoadNetwork.get_closest_lane_index": "c096c36847553fd0",
    "highway_env.road.road:Road.__init__": "e35c6851f05630ce",
    "highway_env.road.road:Road.act": "ce0167736a7ff43f",
    "highway_env.road.road:Road.step": "f8751851df05287f",
    "highway_env.road.road:Road.neighbour_vehicles": "6401966dd2bc7350",
    "highway_env.road.road:Road.close_objects_to": "47179eca9acfb7e7",
    "highway_env.road.regulation:RegulatedRoad.step": "44951c619af6090e",
    "highway_env.road.regulation:RegulatedRoad.enforce_road_rules": "5400868611449615",
    "highway_env.road.regulation:RegulatedRoad.respect_priorities": "e832cba34bd238fc",
    "highway_env.road.regulation:RegulatedRoad.is_conflict_possible": "e1afba96e3f9b2cf",
    "highway_env.road.lane:AbstractLane.on_lane": "737440dd0b30c7fd",
    "highway_env.road.lane:AbstractLane.distance_with_heading": "d3bfb2b18b4589ad",
    "highway_env.road.lane:AbstractLane.local_angle": "7b7f68bcde031101",
    "highway_env.road.lane:StraightLane.__init__": "3ba0b4f059ee0c45",
    "highway_env.road.lane:StraightLane.local_coordinates": "cc85099a835712ba",
    "highway_env.road.lane:StraightLane.heading_at": "40d21b3b5c900fc8",
    "highway_env.road.lane:StraightLane.width_at": "a3f9e9578226633b",
    "highway_env.road.lane:SineLane.local_coordinates": "235d405048854765",
    "highway_env.road.lane:SineLane.heading_at": "97a0a1c128de40a7",
    "highway_env.road.lane:CircularLane.__init__": "5c9e2d561b2e1429",
    "highway_env.road.lane:CircularLane.local_coordinates": "e4af601b09c668fd",
    "highway_env.road.lane:CircularLane.heading_at": "5d696b860219de4e",
    "highway_env.road.lane:CircularLane.width_at": "a3f9e9578226633b",
    "highway_env.utils:wrap_to_pi": "603d745ca127a314",
    "highway_env.utils:lmap": "ed6e74b005122a31",
    "highway_env.utils:not_zero": "f9806f813c24b658",
    "highway_env.vehicle.objects:RoadObject.handle_collisions": "22d09daae961356d",
    "highway_env.vehicle.objects:RoadObject._is_colliding": "0855e4f7e45cfac5",
    "highway_env.vehicle.objects:RoadObject.to_dict": "ed4d3778d2d84c34",
    "highway_env.vehicle.objects:RoadObject.direction": "a4c77726611faa88",
    "highway_env.vehicle.objects:RoadObject.lane_distance_to": "4db4f2b77cf0bdbe",
    "highway_env.vehicle.kinematics:Vehicle.act": "fdb4fe0b64f7e4eb",
    "highway_env.vehicle.kinematics:Vehicle.step": "da2898cee3d632de",
    "highway_env.vehicle.kinematics:Vehicle.on_state_update": "2335ae4ab21c22c5",
    "highway_env.vehicle.kinematics:Vehicle.velocity": "8306b4e7bb130034",
    "highway_env.vehicle.kinematics:Vehicle.to_dict": "9196357e8d9ad247",
    "highway_env.vehicle.controller:ControlledVehicle.steering_control": "43c0c692d1dee36c",
    "highway_env.vehicle.controller:ControlledVehicle.predict_trajectory_constant_speed": (
        "4039d47111fcc524"
    ),
    "highway_env.vehicle.behavior:IDMVehicle.act": "c0f254a624d328a2",
    "highway_env.vehicle.behavior:IDMVehicle.step": "0a9d69d92d9e714f",
    "highway_env.vehicle.behavior:IDMVehicle.acceleration": "39b9ba61a36409b0",
    "highway_env.envs.common.observation:KinematicObservation.__init__": "2e1ef3c82904affd",
    "highway_env.envs.common.observation:KinematicObservation.normalize_obs": "81370e6f2cc10bb0",
    "highway_env.envs.common.observation:KinematicObservation.observe": "bc4a7a71c6c3a8ee",
    "highway_env.envs.common.abstract:AbstractEnv.define_spaces": "8b9779b2d1b8f9f5",
    "highway_env.envs.common.abstract:AbstractEnv._simulate": "b02e8250d76fda79",
    "highway_env.envs.intersection_env:IntersectionEnv._make_road": "df9bb638893b794e",
    "highway_env.envs.merge_env:MergeEnv._make_road": "d19e65b91b8bf793",
    "highway_env.envs.highway_env:HighwayEnv._create_road": "0af08c25507d6dec",
    "highway_env.vehicle.controller:ControlledVehicle.follow_road": "64dcd58fe8bf5f73",
    "highway_env.road.lane:AbstractLane.after_end": "e3abae0b2fd4d84f",
    # what telldrive.driving.batched reimplements on arrays, or calls at decision times
    "highway_env.vehicle.behavior:IDMVehicle.desired_gap": "fe6699a416db83f2",
    "highway_env.vehicle.behavior:IDMVehicle.change_lane_policy": "fd17bcecf4e9a6d3",
    "highway_env.vehicle.behavior:IDMVehicle.mobil": "b5735ff10b6cde58",
    "highway_env.vehicle.controller:ControlledVehicle.act": "0112c74c240362c5",
    "highway_env.vehicle.controller:ControlledVehicle.speed_control": "7f396ad3b09632bd",
    "highway_env.vehicle.controller:MDPVehicle.act": "8641588076a2069d",
    "highway_env.vehicle.kinematics:Vehicle.clip_actions": "fe72ee0bf6986dac",
    "highway_env.road.road:RoadNetwork.next_lane": "36662f15cd1ea4ff",
    "highway_env.road.road:RoadNetwork.side_lanes": "aca319c3ce6dd489",
    "highway_env.road.road:RoadNetwork.position_heading_along_route": "4e3e9c1163b5d775",
    "highway_env.road.lane:AbstractLane.is_reachable_from": "75ae04d01e5a7427",
    "highway_env.road.lane:StraightLane.position": "526516b42bbb4d3d",
    "highway_env.road.lane:SineLane.position": "1097d806e7f4f40e",
    "highway_env.road.lane:CircularLane.position": "3e644cd63eda8d18",
    "highway_env.utils:do_every": "6bc9a36388d1e424",
    "highway_env.utils:rotated_rectangles_intersect": "2e2b315f059725d2",
    "highway_env.utils:are_polygons_intersecting": "4f6d96ef2346ff70",
    "highway_env.vehicle.objects:RoadObject.polygon": "2ff76f380e68c8f9",
}


def _source(path: str) -> str:
    module_name, qualname = path.split(":")
    obj: object = importlib.import_module(module_name)
    for part in qualname.split("."):
        obj = inspect.getattr_static(obj, part)
    if isinstance(obj, staticmethod | classmethod):
        obj = obj.__func__
    if isinstance(obj, property):
        obj = obj.fget
    return inspect.getsource(obj)  # type: ignore[arg-type]


def sha256_of(path: str) -> str:
    return hashlib.sha256(_source(path).encode()).hexdigest()[:16]


def test_highway_env_version_is_pinned() -> None:
    version = importlib.metadata.version("highway-env")
    assert version == HIGHWAY_ENV_VERSION, (
        f"highway-env {version} installed; telldrive.driving.fast is verified against "
        f"{HIGHWAY_ENV_VERSION} only (see docs/simulation.md)"
    )


@pytest.mark.parametrize("path", sorted(PINNED))
def test_upstream_code_is_unchanged(path: str) -> None:
    digest = sha256_of(path)
    assert digest == PINNED[path], (
        f"upstream {path} changed (sha256 {digest}..., pinned {PINNED[path]}...): "
        "telldrive.driving.fast overrides or relies on it; re-check the fast classes against "
        "it, run tests/driving/test_fast_equivalence.py, then update the pin"
    )
