"""The store's tests without HTTP; tests/services/memory shares DIM, random_z, rng and
store_config_factory."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import pytest

from telldrive.memory import StoreConfig

DIM = 29  # telldrive.driving.FEATURE_DIM: the store's default vector length
C = TypeVar("C", bound=StoreConfig)


def random_z(rng: np.random.Generator, n: int | None = None) -> np.ndarray:
    return rng.normal(size=(DIM,) if n is None else (n, DIM)).astype(np.float32)


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(0)


def store_config_factory(cls: type[C], tmp_path: Path) -> Callable[..., C]:
    """``cls(**kw)`` (StoreConfig or the service's Settings), its db in ``tmp_path`` unless
    ``kw`` names one."""

    def make(**kw: Any) -> C:
        kw.setdefault("db_path", str(tmp_path / "memory.sqlite3"))
        kw.setdefault("synchronous", "NORMAL")  # durability is tested by the system tests
        return cls(**kw)

    return make


@pytest.fixture
def make_config(tmp_path: Path) -> Any:
    return store_config_factory(StoreConfig, tmp_path)
