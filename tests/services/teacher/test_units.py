"""Pieces a user meets indirectly: settings and the worker command.

The engine's own pieces (cache key, Retry-After, Omega's segment) are tested next to their code,
in tests/teachers.
"""

from __future__ import annotations

import pytest
from typer.testing import CliRunner

from services.teacher.settings import Settings
from telldrive.cli import app
from telldrive.teachers.config import EngineConfig


def test_settings_come_from_the_teacher_prefix(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("TELLDRIVE_TEACHER_BACKEND", "openai")
    monkeypatch.setenv("TELLDRIVE_TEACHER_OPENAI_MODEL", "llama3")
    monkeypatch.setenv("TELLDRIVE_API_TOKEN", "shared")
    s = Settings()
    assert (s.backend, s.openai_model, s.port) == ("openai", "llama3", 8002)
    assert s.token_matches("shared") and not s.token_matches("other")


def test_the_engine_gets_the_engine_options_and_the_memory_token(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setenv("TELLDRIVE_API_TOKEN", "shared")
    config = Settings(backend="openai", k_memories=5, redis_url="redis://x").engine_config()
    assert type(config) is EngineConfig and (config.backend, config.k_memories) == ("openai", 5)
    assert config.memory_token is not None and config.memory_token.get_secret_value() == "shared"
    own = Settings(memory_token="own").engine_config().memory_token
    assert own is not None and own.get_secret_value() == "own"
    # the library reads the service's variables the same way (an experiment's LLM teacher)
    monkeypatch.setenv("TELLDRIVE_TEACHER_K_MEMORIES", "7")
    assert EngineConfig.from_env(backend="openai") == Settings(backend="openai").engine_config()


def test_worker_command_refuses_to_start_without_redis(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("TELLDRIVE_TEACHER_REDIS_URL", raising=False)
    result = CliRunner().invoke(app, ["teacher", "worker"])
    assert result.exit_code == 2 and "redis" in result.output.lower()
    result = CliRunner().invoke(
        app, ["teacher", "worker", "--redis-url", "redis://x", "--workers", "0"]
    )
    assert result.exit_code == 2
