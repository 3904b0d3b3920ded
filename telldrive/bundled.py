"""The students that ship with the package (``telldrive/students/``), and seeding a registry.

``telldrive up`` calls ``seed_registry`` on its model registry: each scenario that has no
version yet gets its bundled student as v1, with the score that ``students.json`` records (its
success on 100 held-out episodes), so that ``/decide`` answers at once and a trained student
replaces it only by scoring at least as well.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from telldrive import registry

STUDENTS = Path(__file__).resolve().parent / "students"


@dataclass(frozen=True)
class Bundled:
    scenario: str
    checkpoint: Path
    score: registry.Score
    record: dict[str, Any]

    def describe(self) -> str:
        low, high = self.record.get("success_ci95", [None, None])
        ci = f" [{low:.0%}, {high:.0%}]" if low is not None and high is not None else ""
        return f"{self.scenario}: bundled la-ppo student, {self.score}{ci} on {self.record['eval']}"


def bundled_students(root: Path = STUDENTS) -> dict[str, Bundled]:
    """The bundled students by scenario (those whose files and record are all there)."""
    try:
        records = json.loads((root / "students.json").read_text())
    except (OSError, ValueError):
        return {}
    out = {}
    for scenario, rec in records.items():
        directory = root / scenario
        if not all((directory / f).is_file() for f in registry.CHECKPOINT_FILES):
            continue
        score = registry.Score(float(rec["success_rate"]), rec.get("mean_return"))
        out[scenario] = Bundled(scenario, directory, score, rec)
    return out


def seed_registry(root: Path | str, redis_url: str | None = None) -> list[Bundled]:
    """Publish each bundled student whose scenario has no version in ``root`` yet; returns
    those published. A registry that holds anything for a scenario is left as it is."""
    seeded = []
    for scenario, b in bundled_students().items():
        if registry.versions(root, scenario):
            continue
        registry.publish(b.checkpoint, root, scenario, redis_url=redis_url, score=b.score)
        seeded.append(b)
    return seeded
