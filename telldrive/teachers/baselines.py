"""Reference policies for evaluation: uniform random, and highway-env's own IDM/MOBIL ego."""

from __future__ import annotations

import numpy as np

from telldrive.schemas import ACTIONS, ActionName, Scene


class RandomPolicy:
    """Uniformly random over the available actions, from its own seeded generator."""

    name = "random"

    def __init__(self, seed: int | None = None) -> None:
        self.rng = np.random.default_rng(seed)

    def choose(self, scene: Scene) -> ActionName:
        options = [a for a in ACTIONS if a in scene.available_actions]
        return options[int(self.rng.integers(len(options)))]
