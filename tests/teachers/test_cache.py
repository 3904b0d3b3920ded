"""The response cache: what shares a key, and the LRU bound."""

from __future__ import annotations

from telldrive.teachers import RuleTeacher
from telldrive.teachers.cache import AdviceCache, scene_key
from tests.teachers.helpers import load_scene


def test_cache_key_ignores_time_and_jitter_but_not_real_change() -> None:
    s = load_scene("intersection")
    key = scene_key(s, "v1", "m", 0.5)
    jitter = s.model_copy(
        update={"time": 9.0, "ego": s.ego.model_copy(update={"x": s.ego.x + 0.01})}
    )
    moved = s.model_copy(update={"ego": s.ego.model_copy(update={"speed": s.ego.speed + 3})})
    assert scene_key(jitter, "v1", "m", 0.5) == key
    assert scene_key(moved, "v1", "m", 0.5) != key
    assert scene_key(s, "v2", "m", 0.5) != key  # a new prompt version never hits old entries


def test_cache_is_a_bounded_lru() -> None:
    cache = AdviceCache(2)
    a = RuleTeacher().advise_one(load_scene("merge"))
    cache.put("x", a)
    cache.put("y", a)
    assert cache.get("x") is a
    cache.put("z", a)  # evicts y, the least recently used
    assert cache.get("y") is None and len(cache) == 2
