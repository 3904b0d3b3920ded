"""/healthz, /readyz and /metrics."""

from __future__ import annotations

from fastapi import APIRouter, Request, Response
from prometheus_client import CONTENT_TYPE_LATEST, generate_latest
from pydantic import Field

from services._http.health import Check, Health, add_probes
from services.memory.metrics import MemoryMetrics
from services.memory.routers.deps import MetricsDep, StoreDep
from telldrive.memory import MemoryStore

router = APIRouter(tags=["ops"])


class MemoryHealth(Health):
    records: dict[str, int] = Field(description="rows per scenario in the table")
    indexed: dict[str, int] = Field(description="vectors per scenario in the in-RAM index")
    consistent: bool = Field(description="the index holds as many vectors as the table rows")
    generation: int = Field(description="write generation of the table (any process)")
    capacity: int


def report(request: Request, _fresh: bool) -> MemoryHealth:
    store: MemoryStore = request.app.state.store
    metrics: MemoryMetrics = request.app.state.metrics
    info = store.status()
    metrics.set_counts(info["indexed"])
    total = sum(info["records"].values())
    index = (
        Check(ok=True, detail=f"the index matches the table ({total} records)")
        if info["consistent"]
        else Check(
            ok=False,
            detail=f"the index does not match the table: {info['indexed']} indexed, "
            f"{info['records']} in the table",
        )
    )
    return MemoryHealth.build("memory", {"index": index}, index.detail, **info)


add_probes(router, report, MemoryHealth, ready_when="its index matches the table")


@router.get("/metrics", summary="Prometheus text format")
def metrics_text(store: StoreDep, metrics: MetricsDep) -> Response:
    metrics.set_counts(store.index.counts())
    return Response(generate_latest(metrics.registry), media_type=CONTENT_TYPE_LATEST)
