"""``telldrive memory ...``: fill the Memory Repository from rule-teacher episodes.

``seed`` drives the rule-based expert through episodes and stores every ``--stride``-th decision
(and every crash) as a record with ``source="seed"``. It writes either to a running memory
service (``--url``, over HTTP, with the bearer token if one is set) or straight into the
service's SQLite file (``--db``, through the service's own store, so dedup, capacity and the
generation counter behave exactly as on the server; a server running on the same file picks the
records up at its next request).

``export`` writes a store's every record (memories and lessons, with their ids, vectors, times
and hit counts) to a JSON file, and ``import`` writes such a file into an empty store: an exact
copy to move a memory to another machine, or to keep beside a run. Neither overwrites anything:
``export`` refuses a file that exists, ``import`` a store that holds records.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from typing import Any

import typer

from telldrive.cli.common import fail, parse_scenarios
from telldrive.schemas import MAX_MEMORY_BATCH, MemoryCreate, MemoryWriteResponse

memory_app = typer.Typer(
    help="The teacher's Memory Repository: seed it from rule-teacher episodes, export it to a "
    "JSON file, import one into an empty store.",
    no_args_is_help=True,
    add_completion=False,
)


def rule_episode_records(
    scenario: str, seed: int, episode: int, stride: int = 3, max_steps: int = 0
) -> list[MemoryCreate]:
    """One rule-teacher episode on ``make_env(scenario, seed=seed)`` as memory records.

    Outcome of a record: the step's reward, whether the step crashed, and
    Omega(s, a) = max(1 / tau_min, beta * 1{crash}) of the scene.
    """
    from telldrive.driving import (
        action_index,
        describe_scene,
        make_env,
        scene_features,
        scene_from_env,
    )
    from telldrive.driving.risk import omega
    from telldrive.teachers import RuleTeacher

    env = make_env(scenario, seed=seed)
    env.reset()
    teacher = RuleTeacher()
    records: list[MemoryCreate] = []
    step = 0
    try:
        while True:
            scene = scene_from_env(env)
            advice = teacher.advise_one(scene)
            _, reward, terminated, truncated, info = env.step(action_index(env, advice.action))
            crashed = bool(info.get("crashed", False))
            if step % stride == 0 or crashed:
                tau = math.inf if scene.tau_min is None else scene.tau_min
                records.append(
                    MemoryCreate(
                        scenario=scene.scenario,
                        z=scene_features(scene).tolist(),
                        scene_text=describe_scene(scene),
                        action=advice.action,
                        reasoning=advice.reasoning,
                        reward=float(reward),
                        crashed=crashed,
                        omega=omega(tau, crashed),
                        source="seed",
                        seed=seed,
                        episode=episode,
                    )
                )
            step += 1
            if terminated or truncated or (max_steps and step >= max_steps):
                return records
    finally:
        env.close()


def seed_records(
    scenario: str, episodes: int, seed: int, stride: int, max_steps: int
) -> Iterator[list[MemoryCreate]]:
    """Episode k runs with seed + k; yields the records of each episode."""
    for k in range(episodes):
        yield rule_episode_records(scenario, seed + k, k, stride, max_steps)


def _http_writer(url: str, token: str | None) -> tuple[Callable[[list[MemoryCreate]], Any], Any]:
    from telldrive.memory_client import MemoryClient

    client = MemoryClient(url, token=token)
    return client.add, client.close


def _db_writer(db: str) -> tuple[Callable[[list[MemoryCreate]], Any], Any]:
    from telldrive.memory import MemoryStore, StoreConfig

    # The service's store, with its TELLDRIVE_MEMORY_* capacity and dedup threshold.
    store = MemoryStore(StoreConfig.from_env(db_path=db)).open()
    return store.add, store.close


@memory_app.command("seed")
def seed_cmd(
    scenario: str = typer.Option("intersection", help="intersection, merge, highway, or all"),
    episodes: int = typer.Option(5, help="rule-teacher episodes per scenario"),
    seed: int = typer.Option(0, help="episode k uses seed + k"),
    stride: int = typer.Option(3, help="store every stride-th decision (crashes always)"),
    max_steps: int = typer.Option(0, help="cut episodes after this many steps; 0: no cut"),
    url: str | None = typer.Option(None, help="memory service URL, e.g. http://127.0.0.1:8001"),
    db: str | None = typer.Option(None, "--db", help="SQLite file of the store, written directly"),
    token: str | None = typer.Option(
        None, envvar="TELLDRIVE_API_TOKEN", help="bearer token for --url", show_default=False
    ),
) -> None:
    """Fill the store from rule-teacher episodes, so a teacher never starts on an empty one."""
    from telldrive.memory_client import MemoryServiceError

    if (url is None) == (db is None):
        fail("give exactly one of --url (a running memory service) and --db (a SQLite file)")
    for name, value, low in (
        ("episodes", episodes, 1),
        ("stride", stride, 1),
        ("max-steps", max_steps, 0),
    ):
        if value < low:
            fail(f"--{name} must be >= {low}, got {value}")
    names = parse_scenarios(scenario)
    try:
        write, close = _http_writer(url, token) if url is not None else _db_writer(str(db))
    except Exception as exc:  # an unreadable file, a bad URL: one line, not a traceback
        fail(f"cannot open the memory store: {exc}")
    try:
        for name in names:
            counts = {"created": 0, "updated": 0, "evicted": 0}
            sent = 0
            for records in seed_records(name, episodes, seed, stride, max_steps):
                for i in range(0, len(records), MAX_MEMORY_BATCH):
                    result: MemoryWriteResponse = write(records[i : i + MAX_MEMORY_BATCH])
                    sent += len(records[i : i + MAX_MEMORY_BATCH])
                    for r in result.results:
                        counts["updated" if r.status == "updated" else "created"] += 1
                    counts["evicted"] += len(result.evicted)
            typer.echo(
                f"{name}: {episodes} episodes, {sent} records sent: {counts['created']} created, "
                f"{counts['updated']} updated (near-duplicates), {counts['evicted']} evicted"
            )
    except MemoryServiceError as exc:
        fail(f"memory service: {exc}")
    finally:
        close()


def _open_db(db: str, must_exist: bool) -> Any:
    from pathlib import Path

    from telldrive.memory import MemoryStore, StoreConfig

    if must_exist and not Path(db).is_file():
        fail(f"--db: no such file: {db}")
    try:
        return MemoryStore(StoreConfig.from_env(db_path=db)).open()
    except Exception as exc:  # not a SQLite file, an unreadable folder: one line
        fail(f"--db: cannot open the memory store {db}: {exc}")


@memory_app.command("export")
def export_cmd(
    db: str = typer.Option(..., "--db", help="SQLite file of the store"),
    out: str = typer.Option(..., "--out", help="JSON file to write (must not exist)"),
) -> None:
    """Write every record of the store, exactly, to a JSON file."""
    import json
    from pathlib import Path

    if Path(out).exists():
        fail(f"--out: {out} exists; give a new file (nothing is overwritten)")
    store = _open_db(db, must_exist=True)
    try:
        data = store.dump()
    finally:
        store.close()
    tmp = Path(out).with_name(f".{Path(out).name}.tmp")
    tmp.write_text(json.dumps(data))
    tmp.replace(out)
    typer.echo(f"{out}: {len(data['memories'])} memories, {len(data['lessons'])} lessons")


@memory_app.command("import")
def import_cmd(
    source: str = typer.Argument(..., help="JSON file written by telldrive memory export"),
    db: str = typer.Option(..., "--db", help="SQLite file of an empty store (created if absent)"),
) -> None:
    """Write an exported store into an empty one: the same ids, vectors, times and hit counts."""
    import json
    from pathlib import Path

    from telldrive.memory import InvalidInput

    try:
        data = json.loads(Path(source).read_text())
    except OSError as exc:
        fail(f"source: cannot read {source}: {exc.strerror}")
    except ValueError as exc:
        fail(f"source: {source} is not JSON: {exc}")
    created = not Path(db).exists()
    store = _open_db(db, must_exist=False)
    try:
        n = store.load_dump(data)
    except InvalidInput as exc:
        store.close()
        if created:  # the empty file this command made; nothing of the user's
            for suffix in ("", "-wal", "-shm", "-journal"):
                Path(db + suffix).unlink(missing_ok=True)
        fail(f"{source}: {exc}")
    finally:
        store.close()
    typer.echo(f"{db}: {n} memories, {len(data.get('lessons', []))} lessons imported")
