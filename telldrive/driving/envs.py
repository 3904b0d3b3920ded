"""The three scenarios of the paper, as subclasses of highway-env's own environments.

- ``intersection``: unprotected left turn at an unsignalized four-way intersection
  (highway-env ``IntersectionEnv``; the ego vehicle comes from the south, lowest priority).
- ``merge``: the ego vehicle starts on the acceleration lane of a high-speed on-ramp and has to
  merge into the two-lane main road before the lane ends (``MergeEnv``'s road; stock merge-v0
  puts the ego vehicle on the main road instead).
- ``highway``: four-lane adaptive cruise in dense traffic (``HighwayEnv``).

Every scenario uses the paper's five actions (``DiscreteMetaAction`` with lateral and
longitudinal meta-actions) and reports ``success``, ``crashed`` and ``speed`` in ``info``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces
from highway_env import utils
from highway_env.envs.common.observation import KinematicObservation, ObservationType
from highway_env.envs.highway_env import HighwayEnv
from highway_env.envs.intersection_env import IntersectionEnv
from highway_env.envs.merge_env import MergeEnv
from highway_env.vehicle.behavior import IDMVehicle
from highway_env.vehicle.controller import ControlledVehicle

from telldrive.driving import fast
from telldrive.driving.observation import EGO_ROWS, EGO_STATE_DEFAULT, ego_rows
from telldrive.driving.vehicles import ProfiledIDMVehicle, TrafficConfig


class IntersectionDriver(ProfiledIDMVehicle):
    """Own class: IntersectionEnv mutates its driver class's IDM constants at every reset."""


class MergeDriver(ProfiledIDMVehicle):
    pass


class HighwayDriver(ProfiledIDMVehicle):
    pass


def _observation(vehicles: int, x: float, y: float, v: float) -> dict[str, Any]:
    return {
        "type": "Kinematics",
        "vehicles_count": vehicles,
        "features": ["presence", "x", "y", "vx", "vy", "cos_h", "sin_h"],
        "features_range": {"x": [-x, x], "y": [-y, y], "vx": [-v, v], "vy": [-v, v]},
        "absolute": False,
        "normalize": True,
        "clip": True,
        "see_behind": True,
        "order": "sorted",
        "flatten": False,
        "observe_intentions": False,
    }


def _five_actions(target_speeds: list[float]) -> dict[str, Any]:
    return {
        "type": "DiscreteMetaAction",
        "longitudinal": True,
        "lateral": True,
        "target_speeds": target_speeds,
    }


def _main_road_io() -> dict[str, Any]:
    """Observation and actions of the two scenarios at highway speed (merge, highway)."""
    return {
        "observation": _observation(10, 150.0, 20.0, 40.0),
        # Down to 10 m/s: abnormal slow drivers (~13 m/s) must not force a crash.
        "action": _five_actions([10.0, 15.0, 20.0, 25.0, 30.0]),
    }


class EgoStateObservation(ObservationType):
    """The Kinematics rows, then the ego-state rows computed from this step's Scene."""

    def __init__(self, env: Any, kinematics: Any) -> None:
        super().__init__(env)
        self.kinematics = kinematics
        #: (scene_key, Scene) of the last observation, reused by ``scene_from_env``
        self.last_scene: tuple[Any, Any] | None = None

    def space(self) -> spaces.Space:
        rows, cols = self.kinematics.space().shape
        return spaces.Box(-1.0, 1.0, (rows + len(EGO_ROWS), cols), dtype=np.float32)

    def observe(self) -> np.ndarray:
        from telldrive.driving.scene import build_scene, scene_key

        kin = np.asarray(self.kinematics.observe(), dtype=np.float32)
        scene = build_scene(self.env)
        self.last_scene = (scene_key(self.env), scene)
        return np.concatenate([kin, ego_rows(scene)])


class TellDriveMixin:
    """What the three scenarios share: traffic profiles, an IDM ego option, success in info."""

    scenario: str = ""
    config: dict[str, Any]
    road: Any
    vehicle: Any
    controlled_vehicles: list[Any]
    observation_type: Any

    @staticmethod
    def common_config() -> dict[str, Any]:
        return {
            # "agent": the ego vehicle follows the actions; "idm": highway-env's own IDM/MOBIL
            # model drives the ego vehicle and actions are ignored (a baseline).
            "ego_policy": "agent",
            "traffic": {},
            # "fast": telldrive.driving.fast (same trajectories, ~3x faster); "stock": upstream.
            "simulation": "fast",
            # Append the ego vehicle's state and its conflicts (TTCP, gaps) to the Kinematics
            # observation: telldrive.driving.observation.EGO_ROWS more rows of 7 features
            # (the paper's o_t); false: the Kinematics matrix alone.
            "ego_state": EGO_STATE_DEFAULT,
        }

    @classmethod
    def scenario_config(cls) -> dict[str, Any]:
        """The scenario's own keys, over ``common_config`` and its highway-env defaults."""
        raise NotImplementedError

    @classmethod
    def default_config(cls) -> dict[str, Any]:
        config: dict[str, Any] = super().default_config()  # type: ignore[misc]
        return utils.update_config(config, {**cls.common_config(), **cls.scenario_config()})

    def _build_road(self) -> None:
        raise NotImplementedError

    def _build_vehicles(self) -> None:
        raise NotImplementedError

    def _reset(self) -> None:
        """highway-env's reset (road, then vehicles) with the scenarios' steps in between."""
        self._build_road()
        self._accelerate_road()
        self._install_traffic()
        self._build_vehicles()
        self._maybe_idm_ego()
        self._check_simulation()

    def _fast(self) -> bool:
        mode = self.config.get("simulation", "fast")
        if mode not in fast.SIMULATIONS:
            raise ValueError(f"simulation must be one of {fast.SIMULATIONS}, got {mode!r}")
        return bool(mode in ("fast", "batched"))

    def _batched(self) -> bool:
        return bool(self.config.get("simulation") == "batched")

    #: set by ``batched.presimulate``: this step's simulation already ran, as part of a batch
    _presimulated: bool = False

    def _simulate(self, action: Any = None) -> None:
        if self._presimulated:
            self._presimulated = False
            return
        if not self._batched():
            super()._simulate(action)  # type: ignore[misc]
            return
        from telldrive.driving import batched

        batched.simulate([self], [action])

    def _accelerate_road(self) -> None:
        if self._fast():
            fast.accelerate(self.road)

    def define_spaces(self) -> None:
        super().define_spaces()  # type: ignore[misc]
        obs_type: Any = self.observation_type
        if self._fast() and type(obs_type) is KinematicObservation:
            config = self.config["observation"]
            self.observation_type = fast.FastKinematicObservation(self, **config)
        if self.config.get("ego_state", EGO_STATE_DEFAULT):
            self.observation_type = EgoStateObservation(self, self.observation_type)
            self.observation_space = self.observation_type.space()

    def _install_traffic(self) -> None:
        self.road.traffic = TrafficConfig(**self.config["traffic"])

    def _maybe_idm_ego(self) -> None:
        if self.config["ego_policy"] != "idm":
            return
        ego = self.vehicle
        idm = IDMVehicle.create_from(ego)
        idm.target_speed = ego.target_speed
        self.road.vehicles[self.road.vehicles.index(ego)] = idm
        self.controlled_vehicles = [idm]

    def _check_simulation(self) -> None:
        """With ``simulation: "batched"``: refuse at reset what the batched simulator would not
        reproduce (the message names the config key)."""
        if self._batched():
            from telldrive.driving import batched

            batched.check_road(self.road)

    def is_success(self) -> bool:
        raise NotImplementedError

    def _info(self, obs: Any, action: Any = None) -> dict[str, Any]:
        info: dict[str, Any] = super()._info(obs, action)  # type: ignore[misc]
        info["scenario"] = self.scenario
        info["crashed"] = bool(self.vehicle.crashed)
        info["speed"] = float(self.vehicle.speed)
        info["success"] = bool(self.is_success())
        return info


class IntersectionScenario(TellDriveMixin, IntersectionEnv):
    """Unprotected left turn; success: the exit reached without a collision.

    The left turn is the ego vehicle's planned route: each road has one lane per direction, so
    ``turn_left`` / ``turn_right`` (lane changes) are never available here and act as ``cruise``.
    """

    scenario = "intersection"

    @classmethod
    def scenario_config(cls) -> dict[str, Any]:
        return {
            "observation": _observation(10, 100.0, 100.0, 20.0),
            "action": _five_actions([0.0, 4.5, 9.0]),
            "duration": 20,  # [s] stock 13 s leaves no time to yield
            "other_vehicles_type": f"{__name__}.IntersectionDriver",
            "traffic": {"mean_speed": 8.0, "speed_std": 1.0},
        }

    def _build_road(self) -> None:
        self._make_road()

    def _build_vehicles(self) -> None:
        if not self._batched():
            self._make_vehicles(self.config["initial_vehicle_count"])
            return
        from telldrive.driving import batched

        with batched.road_steps(self):  # the 45-step warm-up of the spawned traffic
            self._make_vehicles(self.config["initial_vehicle_count"])

    def is_success(self) -> bool:
        return bool(self.has_arrived(self.vehicle) and not self.vehicle.crashed)


class MergeScenario(TellDriveMixin, MergeEnv):
    """High-speed ramp merge: start on the on-ramp, merge left into the main road.

    Road (stock MergeEnv): main road a>b>c>d with lanes 0 (left) and 1 (right); the ramp j>k>b
    joins as lane 2 of b>c, the acceleration lane (x in [230, 310] m), which ends at an obstacle.
    Success: past ``goal_x`` on a main-road lane without a collision.
    """

    scenario = "merge"

    @classmethod
    def scenario_config(cls) -> dict[str, Any]:
        return {
            **_main_road_io(),
            "duration": 30,  # [s]
            "other_vehicles_type": f"{__name__}.MergeDriver",
            "traffic": {"mean_speed": 24.0, "speed_std": 2.0},
            "vehicles_count": 8,  # on the main road
            "ego_start": 60.0,  # [m] along the ramp
            "ego_speed": 20.0,  # [m/s]
            "goal_x": 370.0,  # [m]
            "collision_reward": -1.0,
            "high_speed_reward": 0.3,
            "main_road_reward": 0.2,
            "arrived_reward": 1.0,
            "reward_speed_range": [15, 30],
        }

    def _build_road(self) -> None:
        self._make_road()

    def _build_vehicles(self) -> None:
        self._make_vehicles()

    def _make_vehicles(self) -> None:
        road = self.road
        ramp = road.network.get_lane(("j", "k", 0))
        ego = self.action_type.vehicle_class(
            road,
            ramp.position(self.config["ego_start"], 0.0),
            speed=self.config["ego_speed"],
            heading=ramp.heading_at(self.config["ego_start"]),
        )
        ego.plan_route_to("d")
        # The ramp joins b>c as lane 2: pin it so the route follows the acceleration lane.
        ego.route = [(f, t, 2 if (f, t) == ("b", "c") else i) for f, t, i in ego.route]
        road.vehicles.append(ego)
        self.vehicle = ego
        self.controlled_vehicles = [ego]

        driver = utils.class_from_path(self.config["other_vehicles_type"])
        count = int(self.config["vehicles_count"])
        # Main-road traffic spread over the 400 m before the end of the merge lane.
        slots = np.linspace(0.0, 300.0, max(count, 1))
        for i in range(count):
            lane_id = int(self.np_random.integers(2))
            lane = road.network.get_lane(("a", "b", lane_id))
            x = float(slots[i] + self.np_random.uniform(-8.0, 8.0))
            if any(
                v.lane_index[2] == lane_id and abs(v.position[0] - x) < 15.0
                for v in road.vehicles[1:]
            ):
                continue
            v = driver(road, lane.position(x, 0.0), speed=float(self.np_random.uniform(20, 26)))
            v.plan_route_to("d")
            v.randomize_behavior()
            road.vehicles.append(v)

    def _on_main_road(self) -> bool:
        _from, _to, lane_id = self.vehicle.lane_index
        return (_from, _to) in {("a", "b"), ("b", "c"), ("c", "d")} and lane_id in (0, 1)

    def _rewards(self, action: int) -> dict[str, float]:
        scaled = utils.lmap(self.vehicle.speed, self.config["reward_speed_range"], [0, 1])
        return {
            "collision_reward": float(self.vehicle.crashed),
            "high_speed_reward": float(np.clip(scaled, 0, 1)),
            "main_road_reward": float(self._on_main_road()),
            "arrived_reward": float(self.is_success()),
        }

    def _reward(self, action: int) -> float:
        return float(sum(self.config.get(name, 0) * r for name, r in self._rewards(action).items()))

    def _is_terminated(self) -> bool:
        return bool(self.vehicle.crashed or self.vehicle.position[0] > self.config["goal_x"])

    def _is_truncated(self) -> bool:
        return bool(self.time >= self.config["duration"])

    def is_success(self) -> bool:
        return bool(
            not self.vehicle.crashed
            and self.vehicle.position[0] > self.config["goal_x"]
            and self._on_main_road()
        )


class HighwayScenario(TellDriveMixin, HighwayEnv):
    """Four-lane adaptive cruise; success: no collision for the whole duration."""

    scenario = "highway"

    @classmethod
    def scenario_config(cls) -> dict[str, Any]:
        return {
            **_main_road_io(),
            "lanes_count": 4,
            "vehicles_count": 20,  # stock 50 runs at ~5 steps/s here
            "duration": 30,  # [s]
            "other_vehicles_type": f"{__name__}.HighwayDriver",
            "traffic": {"mean_speed": 24.0, "speed_std": 2.0},
        }

    def _build_road(self) -> None:
        self._create_road()

    def _build_vehicles(self) -> None:
        self._create_vehicles()

    def is_success(self) -> bool:
        return bool(not self.vehicle.crashed and self.time >= self.config["duration"])


SCENARIO_CLASSES: dict[str, type[TellDriveMixin]] = {
    "intersection": IntersectionScenario,
    "merge": MergeScenario,
    "highway": HighwayScenario,
}


def ego_is_controlled(env: Any) -> bool:
    return isinstance(env.vehicle, ControlledVehicle)
