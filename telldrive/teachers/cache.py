"""Response cache: LLM advice keyed on a quantized scene, the prompt version and the model."""

from __future__ import annotations

import hashlib
import json
from collections import OrderedDict
from typing import Any

from telldrive.schemas import Advice, Scene


def _quantize(x: Any, step: float) -> Any:
    if isinstance(x, float):
        return round(x / step)
    if isinstance(x, dict):
        return {k: _quantize(v, step) for k, v in x.items()}
    if isinstance(x, list):
        return [_quantize(v, step) for v in x]
    return x


def scene_key(scene: Scene, prompt_version: str, model: str, step: float, extra: str = "") -> str:
    """Scenes that differ by less than ``step`` (m, m/s, s, rad) share a key; time is ignored,
    and so are vehicle ids (an index in the road's list, not an identity)."""
    data = scene.model_dump(mode="json", exclude={"time"})
    for v in data["vehicles"]:
        v.pop("id", None)
    for z in data["geometry"]["conflict_zones"]:
        z.pop("vehicle_id", None)
    blob = json.dumps([prompt_version, model, extra, _quantize(data, step)], sort_keys=True)
    return hashlib.blake2b(blob.encode(), digest_size=16).hexdigest()


class AdviceCache:
    """A bounded LRU map."""

    def __init__(self, size: int) -> None:
        self.size = size
        self._items: OrderedDict[str, Advice] = OrderedDict()

    def get(self, key: str) -> Advice | None:
        advice = self._items.get(key)
        if advice is not None:
            self._items.move_to_end(key)
        return advice

    def put(self, key: str, advice: Advice) -> None:
        if self.size <= 0:
            return
        self._items[key] = advice
        self._items.move_to_end(key)
        while len(self._items) > self.size:
            self._items.popitem(last=False)

    def clear(self) -> None:
        self._items.clear()

    def __len__(self) -> int:
        return len(self._items)
