"""Other drivers: highway-env's IDM/MOBIL vehicle with the paper's three driver profiles.

The paper simulates conservative, standard and aggressive drivers that differ in desired speed,
acceleration and spacing tolerance, with speeds from a normal distribution and a 15% share of
abnormal-speed drivers. A profile is drawn per vehicle from the road's random generator (so the
same seed gives the same traffic) when highway-env calls ``randomize_behavior``.
"""

from __future__ import annotations

from dataclasses import dataclass

from highway_env.vehicle.behavior import IDMVehicle
from pydantic import BaseModel, ConfigDict, Field, model_validator


@dataclass(frozen=True)
class DriverProfile:
    name: str
    speed_factor: float  # desired speed relative to the scenario's mean []
    time_wanted: float  # IDM desired time headway [s]
    distance_offset: float  # added to IDM jam distance [m]
    comfort_acc_max: float  # IDM desired maximum acceleration [m/s2]
    comfort_acc_min: float  # IDM desired maximum deceleration [m/s2]
    politeness: float  # MOBIL politeness [0, 1]


PROFILES: dict[str, DriverProfile] = {
    "conservative": DriverProfile("conservative", 0.88, 2.0, 2.0, 2.0, -4.0, 0.5),
    "standard": DriverProfile("standard", 1.0, 1.5, 0.0, 3.0, -5.0, 0.2),
    "aggressive": DriverProfile("aggressive", 1.12, 1.0, -1.5, 4.0, -6.0, 0.0),
}


class TrafficConfig(BaseModel):
    """Traffic generation knobs (the env config key ``traffic``)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    mean_speed: float = Field(gt=0, description="mean desired speed of other drivers [m/s]")
    speed_std: float = Field(ge=0, description="std of the desired speed [m/s]")
    abnormal_share: float = Field(
        default=0.15, ge=0, le=1, description="share of abnormal-speed drivers (paper: 15%)"
    )
    abnormal_factors: tuple[float, float] = Field(
        default=(0.6, 1.3), description="desired-speed factors of slow and fast abnormal drivers"
    )
    profile_weights: tuple[float, float, float] = Field(
        default=(0.3, 0.5, 0.2), description="conservative, standard, aggressive"
    )

    @model_validator(mode="after")
    def _weights(self) -> TrafficConfig:
        if any(w < 0 for w in self.profile_weights) or sum(self.profile_weights) <= 0:
            raise ValueError("profile_weights must be >= 0 with a positive sum")
        return self


class ProfiledIDMVehicle(IDMVehicle):
    """IDM/MOBIL driver whose parameters come from a randomly drawn driver profile."""

    profile: str = "standard"
    abnormal: bool = False

    def randomize_behavior(self) -> None:
        super().randomize_behavior()  # IDM delta exponent, as stock
        traffic: TrafficConfig | None = getattr(self.road, "traffic", None)
        if traffic is None:
            return
        rng = self.road.np_random
        weights = [w / sum(traffic.profile_weights) for w in traffic.profile_weights]
        name = ("conservative", "standard", "aggressive")[int(rng.choice(3, p=weights))]
        p = PROFILES[name]
        # The class value, which IntersectionEnv itself sets on the driver class at reset.
        base_distance = float(
            next(
                k.__dict__["DISTANCE_WANTED"]
                for k in type(self).__mro__
                if "DISTANCE_WANTED" in k.__dict__
            )
        )
        self.profile = name
        self.TIME_WANTED = p.time_wanted
        self.DISTANCE_WANTED = base_distance + p.distance_offset
        self.COMFORT_ACC_MAX = p.comfort_acc_max
        self.COMFORT_ACC_MIN = p.comfort_acc_min
        self.POLITENESS = p.politeness
        speed = traffic.mean_speed * p.speed_factor + traffic.speed_std * float(rng.normal())
        self.abnormal = bool(rng.uniform() < traffic.abnormal_share)
        if self.abnormal:
            speed *= traffic.abnormal_factors[int(rng.integers(2))]
        self.target_speed = float(max(speed, 1.0))
