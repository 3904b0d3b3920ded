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


def test_the_predictive_backend_keeps_at_most_eight_models_dropping_the_least_recently_used() -> (
    None
):
    from telldrive.teachers.engine import PREDICTIVE_MODELS, TeacherEngine
    from telldrive.teachers.params import RuleParams
    from telldrive.teachers.rule import RuleTeacher

    scene = load_scene("intersection")
    engine = TeacherEngine(EngineConfig(backend="predictive"))
    rules = [RuleTeacher(params=RuleParams(buffer_s=0.1 * i)) for i in range(PREDICTIVE_MODELS + 2)]

    async def advise(rule: RuleTeacher) -> str:
        return (await engine._advise_predictive(scene, rule, None)).source

    async def run() -> list[float]:
        sources = [await advise(rule) for rule in rules[:PREDICTIVE_MODELS]]
        assert set(sources) == {"predictive"}
        kept = dict(engine._predictive)
        await advise(rules[0])  # used again: now the most recent
        assert engine._predictive == kept  # the same models, not rebuilt
        await advise(rules[PREDICTIVE_MODELS])  # one too many: rules[1]'s model goes
        await advise(rules[PREDICTIVE_MODELS + 1])  # and then rules[2]'s
        return [t.fallback.params.buffer_s for t in engine._predictive.values()]

    try:
        kept_buffers = asyncio.run(run())
    finally:
        engine.close()
    assert len(kept_buffers) == PREDICTIVE_MODELS
    assert sorted(round(b, 1) for b in kept_buffers) == [0.0, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9]
