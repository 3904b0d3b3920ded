from __future__ import annotations

import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from services.memory.app import create_app
from services.memory.settings import Settings
from telldrive.testing import client_factory
from tests.memory.conftest import (  # noqa: F401 (rng: the fixture)
    DIM,
    random_z,
    rng,
    store_config_factory,
)

with warnings.catch_warnings():
    warnings.simplefilter("ignore")  # starlette's notice about httpx; the client works

TOKEN = "s3cret-token"


def record(z: Any, action: str = "cruise", scenario: str = "intersection", **kw: Any) -> dict:
    return {
        "scenario": scenario,
        "z": [float(v) for v in z],
        "scene_text": kw.pop("scene_text", "a scene"),
        "action": action,
        **kw,
    }


@pytest.fixture
def make_settings(tmp_path: Path) -> Any:
    return store_config_factory(Settings, tmp_path)


@pytest.fixture
def make_client(make_settings: Any) -> Iterator[Any]:
    with client_factory(lambda **kw: create_app(make_settings(**kw))) as make:
        yield make


@pytest.fixture
def client(make_client: Any) -> Any:
    return make_client(capacity=0)


@pytest.fixture(scope="session")
def scene() -> Any:
    """A hand-built intersection scene (no env: these tests stay independent of highway-env)."""
    from telldrive.schemas import Scene

    conflict = {
        "kind": "crossing",
        "x": 2.0,
        "y": -2.0,
        "ego_distance": 20.0,
        "other_distance": 25.0,
        "ttcp_ego": 2.5,
        "ttcp_other": 3.0,
        "ttcp": 3.0,
        "delta_ttcp": 0.5,
        "danger": "critical",
    }
    vehicle = {
        "id": 1,
        "lane": "o1>ir1:0",
        "lane_id": 0,
        "x": 30.0,
        "y": -2.0,
        "rel_x": 25.0,
        "rel_y": -5.0,
        "vx": -8.0,
        "vy": 0.0,
        "speed": 8.0,
        "heading": 3.14,
        "length": 5.0,
        "profile": "standard",
        "destination": "o3",
        "conflict": conflict,
    }
    return Scene.model_validate(
        {
            "scenario": "intersection",
            "time": 1.0,
            "ego": {
                "lane": "o0>ir0:0",
                "lane_id": 0,
                "x": 2.0,
                "y": 40.0,
                "vx": 0.0,
                "vy": -8.0,
                "speed": 8.0,
                "heading": -1.57,
                "acceleration": 0.0,
                "target_speed": 9.0,
                "target_speeds": [0.0, 4.5, 9.0],
                "route": ["o0>ir0:0", "ir0>il1:0"],
                "distance_to_goal": 80.0,
                "distance_to_junction": 20.0,
                "distance_to_lane_end": None,
                "on_main_road": True,
                "crashed": False,
            },
            "vehicles": [vehicle],
            "gaps": [],
            "available_actions": ["slow_down", "cruise", "speed_up"],
            "geometry": {
                "description": "four-way intersection",
                "lanes_count": 1,
                "speed_limit": 9.0,
                "goal": "turn left",
                "conflict_zones": [{"vehicle_id": 1, "x": 2.0, "y": -2.0, "danger": "critical"}],
            },
            "tau_min": 3.0,
        }
    )
