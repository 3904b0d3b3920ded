from __future__ import annotations

import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from services.student.app import create_app
from services.student.settings import Settings
from telldrive import registry
from telldrive.testing import client_factory
from tests.services.student.helpers import example_observation, make_checkpoint

with warnings.catch_warnings():
    warnings.simplefilter("ignore")  # starlette's notice about httpx; the client works

TOKEN = "s3cret-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}


@pytest.fixture
def reg(tmp_path: Path) -> Path:
    return tmp_path / "registry"


@pytest.fixture
def publish(tmp_path: Path, reg: Path) -> Any:
    """publish(scenario, seed=..., algo=...) -> the new version number."""
    counter = iter(range(10_000))

    def do(scenario: str = "intersection", **kw: Any) -> int:
        ckpt = make_checkpoint(tmp_path / f"ckpt{next(counter)}", scenario, **kw)
        return registry.publish(ckpt, reg, scenario).version

    return do


@pytest.fixture
def make_client(reg: Path) -> Iterator[Any]:
    def build(**kw: Any) -> Any:
        kw.setdefault("registry", str(reg))
        return create_app(Settings(**kw))

    with client_factory(build, raise_server_exceptions=False) as make:
        yield make


obs = example_observation
