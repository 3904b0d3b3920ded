"""The Teacher protocol: anything that turns scenes into advice."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol, runtime_checkable

from telldrive.schemas import Advice, Scene


@runtime_checkable
class Teacher(Protocol):
    """A teacher advises on a batch of scenes, one Advice per scene, in order.

    A remote teacher may leave an entry ``None`` when its answer missed the deadline; the
    trainer masks such states out.
    """

    name: str

    def advise(self, scenes: list[Scene]) -> Sequence[Advice | None]: ...
