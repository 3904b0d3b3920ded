"""/lessons: the reflection output (constraint, prompt, policy), scoped by scenario."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, status

from services.memory.routers.deps import AUTH, RecordId, StoreDep
from telldrive.schemas import LessonCreate, LessonPublic, LessonUpdate, ScenarioName

router = APIRouter(prefix="/lessons", tags=["lessons"])
_AUTH_ERROR: dict[int | str, dict[str, Any]] = {
    401: {"description": "missing or wrong bearer token"}
}


@router.post("", dependencies=AUTH, status_code=status.HTTP_201_CREATED, responses=_AUTH_ERROR)
def create_lesson(store: StoreDep, lesson: LessonCreate) -> LessonPublic:
    return store.add_lesson(lesson)


@router.get("", summary="Lessons, oldest first, filtered by scenario and active flag")
def list_lessons(
    store: StoreDep, scenario: ScenarioName | None = None, active: bool | None = None
) -> list[LessonPublic]:
    return store.lessons(scenario, active)


@router.patch(
    "/{lesson_id}",
    dependencies=AUTH,
    responses={**_AUTH_ERROR, 404: {"description": "no such lesson"}},
)
def update_lesson(store: StoreDep, lesson_id: RecordId, update: LessonUpdate) -> LessonPublic:
    return store.update_lesson(lesson_id, update)
