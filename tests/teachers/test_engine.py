"""The Decision Engine as library code: in-process, without the teacher service."""

from __future__ import annotations

import asyncio
import subprocess
import sys

from telldrive.teachers.config import EngineConfig
from telldrive.teachers.engine import open_engine
from telldrive.teachers.metrics import NullMetrics
from tests.teachers.helpers import load_scene

LIBRARY = (
    "telldrive.teachers.engine",
    "telldrive.teachers.reflection",
    "telldrive.memory",
    "telldrive.experiments.teachers",
)


def test_the_library_loads_no_service_and_no_web_framework() -> None:
    code = (
        "import importlib, sys\n"
        f"for name in {LIBRARY!r}:\n"
        "    importlib.import_module(name)\n"
        "roots = {m.split('.')[0] for m in sys.modules}\n"
        "print(sorted(roots & {'services', 'fastapi', 'starlette', 'prometheus_client'}))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout


def test_an_in_process_engine_advises_and_counts_nothing() -> None:
    scene = load_scene("intersection")

    async def advise() -> list:
        async with open_engine(EngineConfig()) as engine:
            assert isinstance(engine.metrics, NullMetrics) and engine.memory is None
            return await engine.advise([scene])

    [advice] = asyncio.run(advise())
    assert advice.source == "rule" and advice.action in scene.available_actions
