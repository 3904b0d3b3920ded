"""/memories: write (one or a batch), search, read, list, delete.

Store errors (InvalidInput: 422, NotFound: 404) are mapped by the app's exception handlers.
"""

from __future__ import annotations

import time
from typing import Annotated, Any

from fastapi import APIRouter, Body, HTTPException, Query, Response, status

from services.memory.routers.deps import AUTH, MetricsDep, RecordId, StoreDep
from telldrive.schemas import (
    MAX_MEMORY_BATCH,
    MemoryCreate,
    MemoryPage,
    MemoryPublic,
    MemoryWriteResponse,
    ScenarioName,
    SearchRequest,
    SearchResponse,
)

router = APIRouter(prefix="/memories", tags=["memories"])

_ERRORS: dict[int | str, dict[str, Any]] = {422: {"description": "invalid input, with a message"}}


def _invalid(message: str) -> HTTPException:
    return HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT, message)


@router.post(
    "",
    dependencies=AUTH,
    status_code=status.HTTP_201_CREATED,
    responses={401: {"description": "missing or wrong bearer token"}, **_ERRORS},
    summary="Store one record or a batch (one transaction: all or nothing)",
)
def create_memories(
    store: StoreDep,
    metrics: MetricsDep,
    body: Annotated[
        MemoryCreate | list[MemoryCreate],
        Body(
            openapi_examples={
                "one": {"value": MemoryCreate.model_config["json_schema_extra"]["examples"][0]},
                "batch": {"value": [MemoryCreate.model_config["json_schema_extra"]["examples"][0]]},
            }
        ),
    ],
) -> MemoryWriteResponse:
    items = body if isinstance(body, list) else [body]
    if not items:
        raise _invalid("the batch is empty")
    if len(items) > MAX_MEMORY_BATCH:
        raise _invalid(f"a batch holds at most {MAX_MEMORY_BATCH} records")
    result = store.add(items)
    for r in result.results:
        metrics.writes.labels(status=r.status).inc()
    metrics.evictions.inc(len(result.evicted))
    metrics.set_counts(store.index.counts())
    return result


@router.post("/search", responses=_ERRORS, summary="The k most similar records (cosine)")
def search_memories(store: StoreDep, metrics: MetricsDep, request: SearchRequest) -> SearchResponse:
    start = time.perf_counter()
    result = store.search(request)
    metrics.search_seconds.observe(time.perf_counter() - start)
    metrics.searches.labels(scenario=result.scenario).inc()
    return result


@router.get("", summary="List records, oldest first")
def list_memories(
    store: StoreDep,
    scenario: ScenarioName | None = None,
    limit: Annotated[int, Query(ge=1, le=1000)] = 100,
    offset: Annotated[int, Query(ge=0, le=2**62)] = 0,
) -> MemoryPage:
    return store.list_memories(scenario, limit, offset)


@router.get("/{memory_id}", responses={404: {"description": "no such record"}})
def get_memory(store: StoreDep, memory_id: RecordId) -> MemoryPublic:
    return store.get(memory_id)


@router.delete(
    "/{memory_id}",
    dependencies=AUTH,
    status_code=status.HTTP_204_NO_CONTENT,
    responses={401: {"description": "missing or wrong bearer token"}, 404: {}},
)
def delete_memory(store: StoreDep, metrics: MetricsDep, memory_id: RecordId) -> Response:
    store.delete(memory_id)
    metrics.set_counts(store.index.counts())
    return Response(status_code=status.HTTP_204_NO_CONTENT)
