"""Faster simulation classes that reproduce highway-env 1.12.1 exactly (see docs/simulation.md).

Selected by the env config key ``"simulation"``: ``"fast"`` (default), ``"stock"``, or
``"batched"`` (``telldrive.driving.batched``: the fast classes, stepped as arrays).
"""

from __future__ import annotations

from telldrive.driving.fast.observation import FastKinematicObservation
from telldrive.driving.fast.road import (
    FastRegulatedRoad,
    FastRoad,
    FastRoadNetwork,
    accelerate,
)

SIMULATIONS = ("fast", "stock", "batched")

__all__ = [
    "SIMULATIONS",
    "FastKinematicObservation",
    "FastRegulatedRoad",
    "FastRoad",
    "FastRoadNetwork",
    "accelerate",
]
