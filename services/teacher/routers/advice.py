"""POST /advise, POST /prompt, POST /reflect."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, HTTPException, Request, status

from services.teacher import shared
from services.teacher.routers.deps import AUTH, EngineDep
from telldrive.schemas import (
    AdviseRequest,
    AdviseResponse,
    ReflectRequest,
    ReflectResponse,
    Scene,
)
from telldrive.teachers.reflection import ReflectionUnavailable, reflect
from telldrive.teachers.rule import UnadvisableScene

router = APIRouter(tags=["teacher"])


@router.post(
    "/advise",
    responses={422: {"description": "a scene that does not validate or cannot be advised on"}},
    summary="Advice for one scene or a batch (one Advice per scene, in order)",
)
async def advise(body: AdviseRequest, engine: EngineDep, request: Request) -> AdviseResponse:
    try:
        advice = await engine.advise(body.batch)
    except UnadvisableScene as exc:
        raise HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT, str(exc)) from exc
    await shared.record(getattr(request.app.state, "redis", None), advice)
    return AdviseResponse(advice=advice)


@router.post("/prompt", summary="The chat messages the LLM would get for a scene (no LLM call)")
async def prompt(scene: Scene, engine: EngineDep) -> dict[str, Any]:
    return {"prompt_version": engine.prompt_version, "messages": await engine.messages(scene)}


@router.post(
    "/reflect",
    dependencies=AUTH,
    responses={401: {"description": "missing or wrong bearer token"}, 503: {}},
    summary="Review an episode: Omega per step; flagged segments become lessons and memories",
)
async def reflect_episode(body: ReflectRequest, engine: EngineDep) -> ReflectResponse:
    try:
        return await reflect(engine, body)
    except ReflectionUnavailable as exc:
        raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, str(exc)) from exc
