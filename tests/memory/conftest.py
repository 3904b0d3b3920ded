"""The store's tests without HTTP; tests/services/memory shares DIM, random_z and rng."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from telldrive.memory import StoreConfig

DIM = 29  # telldrive.driving.FEATURE_DIM: the store's default vector length


def random_z(rng: np.random.Generator, n: int | None = None) -> np.ndarray:
    return rng.normal(size=(DIM,) if n is None else (n, DIM)).astype(np.float32)


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(0)


@pytest.fixture
def make_config(tmp_path: Path) -> Any:
    def make(**kw: Any) -> StoreConfig:
        kw.setdefault("db_path", str(tmp_path / "memory.sqlite3"))
        kw.setdefault("synchronous", "NORMAL")  # durability is tested by the system tests
        return StoreConfig(**kw)

    return make
