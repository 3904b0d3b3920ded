"""HTTP clients for the memory service (the teacher's Memory Repository).

``MemoryClient`` (sync) and ``AsyncMemoryClient`` speak the service's JSON API with the models of
``telldrive.schemas``; a 4xx/5xx answer raises ``MemoryServiceError`` with the server's message.
Nothing connects until the first request.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Generic, Self, TypeVar

import httpx

from telldrive.schemas import (
    LessonCreate,
    LessonPublic,
    LessonUpdate,
    MemoryCreate,
    MemoryPage,
    MemoryPublic,
    MemoryWriteResponse,
    ScenarioName,
    SearchRequest,
    SearchResponse,
)


class MemoryServiceError(RuntimeError):
    """The service refused a request (status_code) or could not be reached (status_code None)."""

    def __init__(self, message: str, status_code: int | None = None) -> None:
        super().__init__(message if status_code is None else f"{status_code}: {message}")
        self.message = message
        self.status_code = status_code


def _headers(token: str | None) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"} if token else {}


def _check(response: httpx.Response) -> httpx.Response:
    if response.is_success:
        return response
    try:
        body = response.json()
        message = body.get("message") or body.get("detail") or response.text
    except ValueError:
        message = response.text
    raise MemoryServiceError(str(message), response.status_code)


def _ready(response: httpx.Response) -> dict[str, Any]:
    """The /readyz body; MemoryServiceError with its state when the service is not ready."""
    try:
        body: dict[str, Any] = response.json()
    except ValueError:
        body = {}
    if response.is_success and isinstance(body, dict):
        return body
    state = body.get("state") if isinstance(body, dict) else None
    raise MemoryServiceError(str(state or response.text[:200]), response.status_code)


def _top_level(model: Any) -> dict[str, Any]:
    """JSON of a request without its own unset (None) fields; nested models stay whole.

    ``exclude_none`` would also drop required-but-null fields inside a Scene
    (``VehicleState.conflict``), which the service then rejects.
    """
    data: dict[str, Any] = model.model_dump(mode="json")
    return {k: v for k, v in data.items() if getattr(model, k) is not None}


def _records(records: MemoryCreate | Sequence[MemoryCreate]) -> Any:
    if isinstance(records, MemoryCreate):
        return _top_level(records)
    return [_top_level(r) for r in records]


def _params(**kwargs: Any) -> dict[str, Any]:
    return {
        k: (str(v).lower() if isinstance(v, bool) else v)
        for k, v in kwargs.items()
        if v is not None
    }


_H = TypeVar("_H", httpx.Client, httpx.AsyncClient)


class _Connection(Generic[_H]):
    """The service at ``base_url``, with the bearer ``token`` if any. ``transport``: an httpx
    transport of the client's kind (sync or async), such as one that mounts an app in-process."""

    _kind: type[_H]

    def __init__(
        self, base_url: str, token: str | None = None, timeout: float = 10.0, transport: Any = None
    ) -> None:
        self._http: _H = self._kind(
            base_url=base_url, headers=_headers(token), timeout=timeout, transport=transport
        )


class MemoryClient(_Connection[httpx.Client]):
    """Blocking client: ``with MemoryClient(url, token) as memory: memory.search(...)``."""

    _kind = httpx.Client

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self._http.close()

    def _call(self, method: str, path: str, **kwargs: Any) -> httpx.Response:
        try:
            return _check(self._http.request(method, path, **kwargs))
        except httpx.HTTPError as exc:
            raise MemoryServiceError(f"memory service unreachable: {exc}") from exc

    def add(self, records: MemoryCreate | Sequence[MemoryCreate]) -> MemoryWriteResponse:
        """Store one record or a batch (one transaction on the server)."""
        response = self._call("POST", "/memories", json=_records(records))
        return MemoryWriteResponse.model_validate(response.json())

    def search(self, request: SearchRequest) -> SearchResponse:
        """``MemoryStore.search`` over HTTP: the records nearest to the request's z or scene."""
        response = self._call("POST", "/memories/search", json=_top_level(request))
        return SearchResponse.model_validate(response.json())

    def get(self, memory_id: int) -> MemoryPublic:
        return MemoryPublic.model_validate(self._call("GET", f"/memories/{memory_id}").json())

    def delete(self, memory_id: int) -> None:
        self._call("DELETE", f"/memories/{memory_id}")

    def list_memories(
        self, scenario: ScenarioName | None = None, limit: int = 100, offset: int = 0
    ) -> MemoryPage:
        params = _params(scenario=scenario, limit=limit, offset=offset)
        return MemoryPage.model_validate(self._call("GET", "/memories", params=params).json())

    def add_lesson(self, lesson: LessonCreate) -> LessonPublic:
        response = self._call("POST", "/lessons", json=lesson.model_dump(mode="json"))
        return LessonPublic.model_validate(response.json())

    def lessons(
        self, scenario: ScenarioName | None = None, active: bool | None = None
    ) -> list[LessonPublic]:
        response = self._call("GET", "/lessons", params=_params(scenario=scenario, active=active))
        return [LessonPublic.model_validate(x) for x in response.json()]

    def update_lesson(self, lesson_id: int, update: LessonUpdate) -> LessonPublic:
        """``MemoryStore.update_lesson`` over HTTP: the fields ``update`` sets, nothing else."""
        body = update.model_dump(mode="json", exclude_none=True)
        response = self._call("PATCH", f"/lessons/{lesson_id}", json=body)
        return LessonPublic.model_validate(response.json())

    def healthz(self) -> dict[str, Any]:
        body: dict[str, Any] = self._call("GET", "/healthz").json()
        return body

    def readyz(self, timeout: float | None = None) -> dict[str, Any]:
        """The readiness body; MemoryServiceError when unreachable or not ready (503)."""
        try:
            response = self._http.get("/readyz", timeout=timeout or self._http.timeout)
        except httpx.HTTPError as exc:
            raise MemoryServiceError(f"memory service unreachable: {exc}") from exc
        return _ready(response)


class AsyncMemoryClient(_Connection[httpx.AsyncClient]):
    """The same API for asyncio callers (the teacher service)."""

    _kind = httpx.AsyncClient

    async def __aenter__(self) -> Self:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.aclose()

    async def aclose(self) -> None:
        await self._http.aclose()

    async def _call(self, method: str, path: str, **kwargs: Any) -> httpx.Response:
        try:
            return _check(await self._http.request(method, path, **kwargs))
        except httpx.HTTPError as exc:
            raise MemoryServiceError(f"memory service unreachable: {exc}") from exc

    async def add(self, records: MemoryCreate | Sequence[MemoryCreate]) -> MemoryWriteResponse:
        response = await self._call("POST", "/memories", json=_records(records))
        return MemoryWriteResponse.model_validate(response.json())

    async def search(self, request: SearchRequest) -> SearchResponse:
        response = await self._call("POST", "/memories/search", json=_top_level(request))
        return SearchResponse.model_validate(response.json())

    async def get(self, memory_id: int) -> MemoryPublic:
        response = await self._call("GET", f"/memories/{memory_id}")
        return MemoryPublic.model_validate(response.json())

    async def lessons(
        self, scenario: ScenarioName | None = None, active: bool | None = None
    ) -> list[LessonPublic]:
        params = _params(scenario=scenario, active=active)
        response = await self._call("GET", "/lessons", params=params)
        return [LessonPublic.model_validate(x) for x in response.json()]

    async def add_lesson(self, lesson: LessonCreate) -> LessonPublic:
        response = await self._call("POST", "/lessons", json=lesson.model_dump(mode="json"))
        return LessonPublic.model_validate(response.json())

    async def readyz(self, timeout: float | None = None) -> dict[str, Any]:
        """The readiness body; MemoryServiceError when unreachable or not ready (503)."""
        try:
            response = await self._http.get("/readyz", timeout=timeout or self._http.timeout)
        except httpx.HTTPError as exc:
            raise MemoryServiceError(f"memory service unreachable: {exc}") from exc
        return _ready(response)
