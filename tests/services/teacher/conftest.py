from __future__ import annotations

import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from services.teacher.app import create_app
from services.teacher.settings import Settings
from telldrive.schemas import Scene
from telldrive.testing import client_factory
from tests.services.teacher.helpers import AppServer, FakeLLM, RedisServer, load_scene, serve

with warnings.catch_warnings():
    warnings.simplefilter("ignore")

TOKEN = "t3acher-token"


@pytest.fixture(scope="session")
def scene() -> Scene:
    return load_scene("intersection")


@pytest.fixture
def redis_server(tmp_path: Path) -> Iterator[RedisServer]:
    server = RedisServer(tmp_path)
    yield server
    server.stop()


@pytest.fixture
def fake_llm() -> Iterator[tuple[FakeLLM, AppServer]]:
    llm = FakeLLM()
    with serve(llm.app()) as server:
        yield llm, server


@pytest.fixture
def llm(fake_llm: tuple[FakeLLM, AppServer]) -> FakeLLM:
    """The fake LLM alone, for the tests that only script its replies."""
    return fake_llm[0]


@pytest.fixture
def memory_server(tmp_path: Path) -> Iterator[AppServer]:
    from services.memory.app import create_app as memory_app
    from services.memory.settings import Settings as MemorySettings

    settings = MemorySettings(
        db_path=str(tmp_path / "memory.sqlite3"), capacity=0, synchronous="NORMAL"
    )
    with serve(memory_app(settings)) as server:
        yield server


@pytest.fixture
def make_client() -> Iterator[Any]:
    def build(**kw: Any) -> Any:
        kw.setdefault("retry_base_s", 0.01)
        return create_app(Settings(**kw))

    with client_factory(build) as make:
        yield make


@pytest.fixture
def llm_client(make_client: Any, fake_llm: tuple[FakeLLM, AppServer]) -> Any:
    """A teacher on the openai backend, talking to the fake LLM over HTTP."""
    _, server = fake_llm
    return make_client(
        backend="openai",
        openai_base_url=f"{server.url}/v1",
        openai_api_key="sk-test",
        timeout_s=1.0,
    )
