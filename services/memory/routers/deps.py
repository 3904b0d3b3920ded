"""Dependencies shared by the routers: the store, the metrics, the bearer-token check."""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Path

from services._http.app import from_state
from services._http.auth import AUTH
from services.memory.metrics import MemoryMetrics
from telldrive.memory import MemoryStore

get_store = from_state("store", MemoryStore)
get_metrics = from_state("metrics", MemoryMetrics)

#: A row id: SQLite INTEGER, so a larger number is a 422, not an overflow (500).
RecordId = Annotated[int, Path(ge=1, le=2**63 - 1)]
StoreDep = Annotated[MemoryStore, Depends(get_store)]
MetricsDep = Annotated[MemoryMetrics, Depends(get_metrics)]


__all__ = ["AUTH"]
