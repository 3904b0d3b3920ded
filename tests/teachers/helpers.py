"""The recorded scenes of tests/teachers/fixtures, one per scenario."""

from __future__ import annotations

from pathlib import Path

from telldrive.schemas import Scene

FIXTURES = Path(__file__).resolve().parent / "fixtures"


def load_scene(scenario: str) -> Scene:
    return Scene.model_validate_json((FIXTURES / f"scene_{scenario}.json").read_text())
