"""Pieces a user meets indirectly: the cache key, Retry-After, Omega, settings, the CLI."""

from __future__ import annotations

import email.utils
import time

import pytest
from typer.testing import CliRunner

from services.teacher.backends import retry_after_s
from services.teacher.cache import AdviceCache, scene_key
from services.teacher.reflection import flagged_segment
from services.teacher.settings import Settings
from telldrive.cli import app
from telldrive.teachers import RuleTeacher
from tests.services.teacher.helpers import load_scene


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


def test_retry_after_reads_seconds_and_http_dates() -> None:
    assert retry_after_s("2") == 2.0
    assert retry_after_s(None) is None and retry_after_s("soon") is None
    date = email.utils.formatdate(time.time() + 30, usegmt=True)
    assert 25 < (retry_after_s(date) or 0) <= 31


def test_flagged_segment_ends_at_the_riskiest_step() -> None:
    seg = flagged_segment([0.1, 0.2, 5.0, 0.3], delta=1.0, window=2)
    assert seg is not None and (seg.first, seg.last) == (1, 2)
    assert flagged_segment([0.1, 0.2], delta=1.0, window=5) is None


def test_settings_come_from_the_teacher_prefix(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("TELLDRIVE_TEACHER_BACKEND", "openai")
    monkeypatch.setenv("TELLDRIVE_TEACHER_OPENAI_MODEL", "llama3")
    monkeypatch.setenv("TELLDRIVE_API_TOKEN", "shared")
    s = Settings()
    assert (s.backend, s.openai_model, s.port) == ("openai", "llama3", 8002)
    assert s.token_matches("shared") and not s.token_matches("other")


def test_worker_command_refuses_to_start_without_redis(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("TELLDRIVE_TEACHER_REDIS_URL", raising=False)
    result = CliRunner().invoke(app, ["teacher", "worker"])
    assert result.exit_code == 2 and "redis" in result.output.lower()
    result = CliRunner().invoke(
        app, ["teacher", "worker", "--redis-url", "redis://x", "--workers", "0"]
    )
    assert result.exit_code == 2
