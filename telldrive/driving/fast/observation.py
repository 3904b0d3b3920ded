"""Kinematics observation without pandas, producing the same float32 arrays as upstream."""

from __future__ import annotations

from typing import Any

import numpy as np
from highway_env.envs.common.observation import KinematicObservation
from highway_env.vehicle.kinematics import Vehicle
from highway_env.vehicle.objects import RoadObject

_DIRECT = frozenset({"presence", "x", "y", "vx", "vy", "heading", "cos_h", "sin_h"})
_RELATIVE = ("x", "y", "vx", "vy")


def _features(obj: Any, wanted: list[str], observe_intentions: bool = True) -> dict[str, Any]:
    """The ``wanted`` entries of ``obj.to_dict()``: computed directly for the stock classes."""
    to_dict = type(obj).to_dict
    if not set(wanted) <= _DIRECT or to_dict not in (Vehicle.to_dict, RoadObject.to_dict):
        d = obj.to_dict(observe_intentions=observe_intentions)
        return {k: d[k] for k in wanted if k in d}
    h = obj.heading
    if to_dict is Vehicle.to_dict:
        direction = np.array([np.cos(h), np.sin(h)])
        velocity = obj.speed * direction
        vx, vy, cos_h, sin_h = velocity[0], velocity[1], direction[0], direction[1]
    else:
        vx, vy, cos_h, sin_h = 0.0, 0.0, np.cos(h), np.sin(h)
    d = {
        "presence": 1,
        "x": obj.position[0],
        "y": obj.position[1],
        "vx": vx,
        "vy": vy,
        "heading": h,
        "cos_h": cos_h,
        "sin_h": sin_h,
    }
    return {k: d[k] for k in wanted if k in d}


class FastKinematicObservation(KinematicObservation):
    """``KinematicObservation`` with the same values, built with numpy instead of pandas."""

    def observe(self) -> np.ndarray:
        if not self.env.road or not self.features_range:
            return super().observe()  # (the latter sets features_range, as upstream does)
        ego = self.observer_vehicle
        relative = list(_RELATIVE)
        origin_needed = not self.absolute
        wanted = list(dict.fromkeys([*self.features, *(relative if origin_needed else [])]))
        rows = [_features(ego, wanted)]
        close_vehicles: Any = self.env.road.close_objects_to(
            ego,
            self.env.PERCEPTION_DISTANCE,
            count=self.vehicles_count - 1,
            see_behind=self.see_behind,
            sort=self.order == "sorted",
            vehicles_only=not self.include_obstacles,
        )
        if close_vehicles:
            origin = rows[0] if origin_needed else None
            for v in close_vehicles[-self.vehicles_count + 1 :]:
                d = _features(v, wanted, self.observe_intentions)
                if not self.observe_intentions:
                    for key in ("cos_d", "sin_d"):
                        if key in d:
                            d[key] = 0
                if origin is not None:
                    for key in relative:
                        if key in d:
                            d[key] -= origin[key]
                rows.append(d)
        missing = [f for f in self.features if any(f not in r for r in rows)]
        if missing:
            return super().observe()
        obs = np.array([[r[f] for f in self.features] for r in rows], dtype=np.float64)
        if self.normalize:
            for feature, f_range in self.features_range.items():
                if feature in self.features:
                    col = self.features.index(feature)
                    x, y = [f_range[0], f_range[1]], [-1, 1]
                    values = y[0] + (obs[:, col] - x[0]) * (y[1] - y[0]) / (x[1] - x[0])
                    if self.clip:
                        values = np.clip(values, -1, 1)
                    obs[:, col] = values
        if obs.shape[0] < self.vehicles_count:
            obs = np.concatenate(
                [obs, np.zeros((self.vehicles_count - obs.shape[0], len(self.features)))]
            )
        if self.order == "shuffled":
            self.env.np_random.shuffle(obs[1:])
        return obs.astype(self.space().dtype)
