"""Settings from the environment, the library's client, and `telldrive memory seed`."""

from __future__ import annotations

import asyncio
from pathlib import Path
from typing import Any

import httpx
import pytest
from typer.testing import CliRunner

from services.memory.app import create_app
from services.memory.settings import Settings
from telldrive.cli import app as cli
from telldrive.memory import MemoryStore, StoreConfig
from telldrive.memory_client import AsyncMemoryClient, MemoryServiceError
from telldrive.schemas import LessonCreate, MemoryCreate, SearchRequest

from .conftest import DIM, TOKEN


def test_settings_come_from_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("TELLDRIVE_MEMORY_DB_PATH", "/tmp/x.sqlite3")
    monkeypatch.setenv("TELLDRIVE_MEMORY_CAPACITY", "0")
    monkeypatch.setenv("TELLDRIVE_MEMORY_PORT", "9123")
    monkeypatch.setenv("TELLDRIVE_API_TOKEN", "shared")
    settings = Settings()
    assert (settings.db_path, settings.capacity, settings.port) == ("/tmp/x.sqlite3", 0, 9123)
    assert settings.api_token is not None and settings.api_token.get_secret_value() == "shared"
    monkeypatch.setenv("TELLDRIVE_MEMORY_API_TOKEN", "own")
    assert Settings().token_matches("own") and not Settings().token_matches("shared")


def test_defaults_are_the_papers() -> None:
    settings = Settings(_env_file=None)  # type: ignore[call-arg]
    assert settings.capacity == 20 and settings.dedup_similarity == 0.99
    assert settings.api_token is None and settings.token_matches(None)


def test_the_store_gets_the_store_options(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("TELLDRIVE_MEMORY_CAPACITY", "7")
    settings = Settings(db_path="/tmp/y.sqlite3", hit_flush_s=3.0)
    config = settings.store_config()
    assert type(config) is StoreConfig
    assert (config.db_path, config.capacity) == ("/tmp/y.sqlite3", 7)
    # `telldrive memory seed --db` reads the service's variables the same way
    assert StoreConfig.from_env(db_path="/tmp/y.sqlite3") == config


def test_async_client_round_trip(make_settings: Any) -> None:
    app = create_app(make_settings(api_token=TOKEN))

    async def main() -> None:
        async with app.router.lifespan_context(app):
            transport = httpx.ASGITransport(app=app)
            async with AsyncMemoryClient("http://memory", TOKEN, transport=transport) as memory:
                z = [1.0] + [0.0] * (DIM - 1)
                written = await memory.add(
                    MemoryCreate(scenario="merge", z=z, scene_text="t", action="cruise")
                )
                found = await memory.search(SearchRequest(scenario="merge", z=z))
                assert found.hits[0].memory.id == written.results[0].id
                await memory.add_lesson(LessonCreate(scenario="merge", kind="prompt", text="x"))
                assert [x.text for x in await memory.lessons("merge", active=True)] == ["x"]
            async with AsyncMemoryClient("http://memory", "wrong", transport=transport) as bad:
                with pytest.raises(MemoryServiceError) as err:
                    await bad.add(
                        MemoryCreate(scenario="merge", z=z, scene_text="t", action="cruise")
                    )
                assert err.value.status_code == 401
                with pytest.raises(MemoryServiceError, match="expects 29"):
                    await bad.search(SearchRequest(scenario="merge", z=[1.0, 2.0]))

    asyncio.run(main())


def _seed_merge(db: Path, steps: int) -> Any:
    """``telldrive memory seed --db db``: one merge episode cut after ``steps`` decisions."""
    result = CliRunner().invoke(
        cli,
        ["memory", "seed", "--scenario", "merge", "--episodes", "1", "--max-steps", str(steps),
         "--stride", "1", "--db", str(db)],
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    return result


@pytest.mark.slow
def test_seed_fills_an_empty_store_from_rule_teacher_episodes(tmp_path: Path) -> None:
    db = tmp_path / "seed.sqlite3"
    result = _seed_merge(db, 3)
    assert "merge: 1 episodes, 3 records sent" in result.output
    store = MemoryStore(StoreConfig(db_path=str(db))).open()
    try:
        page = store.list_memories("merge", 10, 0)
        assert 1 <= page.total <= 3  # near-duplicate steps merge
        assert {m.source for m in page.items} == {"seed"}
        assert all(m.action in ("slow_down", "cruise", "speed_up", "turn_left", "turn_right")
                   for m in page.items)  # fmt: skip
        hits = store.search(SearchRequest(scenario="merge", z=page.items[0].z, k=1)).hits
        assert hits[0].memory.id == page.items[0].id
    finally:
        store.close()


def test_seed_needs_exactly_one_target() -> None:
    result = CliRunner().invoke(cli, ["memory", "seed", "--episodes", "1"])
    assert result.exit_code == 2
    assert "give exactly one of --url" in result.output


def test_export_then_import_copies_a_store_exactly_and_overwrites_nothing(tmp_path: Path) -> None:
    src, dst, out = tmp_path / "a.sqlite3", tmp_path / "b.sqlite3", tmp_path / "a.json"
    _seed_merge(src, 4)
    done = CliRunner().invoke(cli, ["memory", "export", "--db", str(src), "--out", str(out)])
    assert done.exit_code == 0, done.output
    done = CliRunner().invoke(cli, ["memory", "import", str(out), "--db", str(dst)])
    assert done.exit_code == 0 and "memories" in done.output, done.output
    stores = [MemoryStore(StoreConfig(db_path=str(p))).open() for p in (src, dst)]
    try:
        a, b = (s.list_memories(None, 100, 0) for s in stores)
        assert a.total >= 1 and a == b  # ids, vectors, times and hit counts
    finally:
        for s in stores:
            s.close()
    # nothing is overwritten: an existing export file, a store that holds records
    for args, message in (
        (["export", "--db", str(src), "--out", str(out)], "--out: "),
        (["import", str(out), "--db", str(dst)], "load into an empty store"),
        (["export", "--db", str(tmp_path / "none.sqlite3"), "--out", str(tmp_path / "n.json")],
         "--db: no such file"),
    ):  # fmt: skip
        result = CliRunner().invoke(cli, ["memory", *args])
        assert result.exit_code == 2 and message in result.output, result.output
    bad = tmp_path / "bad.json"
    bad.write_text('{"memories": []}')
    result = CliRunner().invoke(cli, ["memory", "import", str(bad), "--db", str(tmp_path / "c")])
    assert result.exit_code == 2 and "format: expected" in result.output, result.output
    assert not (tmp_path / "c").exists()  # a refused import leaves no store behind
