"""The store without HTTP: dedup, eviction, atomic batches, the index against the table."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from sqlalchemy import event

from telldrive.memory import InvalidInput, MemoryStore, NotFound
from telldrive.schemas import LessonCreate, MemoryCreate, SearchRequest

from .conftest import DIM, random_z


def mc(z: Any, action: str = "cruise", scenario: str = "intersection", **kw: Any) -> MemoryCreate:
    return MemoryCreate(
        scenario=scenario, z=[float(v) for v in z], scene_text="s", action=action, **kw
    )


def search(store: MemoryStore, z: Any, k: int = 3, scenario: str = "intersection") -> list[int]:
    hits = store.search(SearchRequest(scenario=scenario, z=[float(v) for v in z], k=k)).hits
    return [h.memory.id for h in hits]


@pytest.fixture
def open_store(make_config: Any) -> Any:
    stores: list[MemoryStore] = []

    def make(**kw: Any) -> MemoryStore:
        store = MemoryStore(make_config(**kw)).open()
        stores.append(store)
        return store

    yield make
    for s in stores:
        s.close()


def test_near_duplicate_with_same_action_updates_the_record(open_store: Any, rng: Any) -> None:
    store = open_store()
    z = random_z(rng)
    first = store.add([mc(z, reasoning="first", reward=1.0)]).results[0]
    again = store.add([mc(z * 1.001 + 1e-4, reasoning="second", reward=-1.0)]).results[0]
    other_action = store.add([mc(z, action="slow_down")]).results[0]
    assert again.status == "updated" and again.id == first.id and again.similarity > 0.99
    assert other_action.status == "created"
    record = store.get(first.id)
    assert (record.reasoning, record.reward) == ("second", -1.0)
    assert store.table_counts()["intersection"] == 2


def test_capacity_evicts_the_least_used_record_first(open_store: Any) -> None:
    store = open_store(capacity=3)
    eye = np.eye(DIM, dtype=np.float32)
    ids = [r.id for r in store.add([mc(eye[i]) for i in range(3)]).results]
    search(store, eye[0], k=1)  # ids[0] and ids[2] are used, ids[1] never
    search(store, eye[2], k=1)
    result = store.add([mc(eye[3])])
    assert result.evicted == [ids[1]]
    assert store.table_counts()["intersection"] == 3
    assert store.get(ids[0]).hit_count == 1  # hit counts reached SQLite before eviction


def test_ties_in_hits_evict_the_least_recently_used(open_store: Any) -> None:
    store = open_store(capacity=2)
    eye = np.eye(DIM, dtype=np.float32)
    _kept, b = (r.id for r in store.add([mc(eye[0]), mc(eye[1])]).results)
    store.add(
        [mc(eye[0] + 1e-4, reasoning="seen again")]
    )  # the first is refreshed by a dedup update
    assert store.add([mc(eye[2])]).evicted == [b]
    assert store.index.counts()["intersection"] == 2 and store.verify()


def test_capacity_is_per_scenario_and_zero_is_unlimited(open_store: Any, rng: Any) -> None:
    store = open_store(capacity=2)
    store.add([mc(v) for v in random_z(rng, 5)] + [mc(random_z(rng), scenario="merge")])
    assert store.table_counts() == {"intersection": 2, "merge": 1, "highway": 0}
    unlimited = open_store(capacity=0, db_path=store.config.db_path + ".2")
    unlimited.add([mc(v) for v in random_z(rng, 50)])
    assert unlimited.table_counts()["intersection"] == 50


def test_a_bad_item_fails_the_whole_batch(open_store: Any, rng: Any) -> None:
    store = open_store()
    good = [mc(v) for v in random_z(rng, 3)]
    with pytest.raises(InvalidInput, match=r"items\[3\]: z has length 2"):
        store.add([*good, mc([1.0, 2.0])])
    assert store.table_counts()["intersection"] == 0


def test_a_fault_mid_transaction_writes_nothing_and_the_index_recovers(
    open_store: Any, rng: Any
) -> None:
    store = open_store()
    store.add([mc(random_z(rng))])
    calls = {"n": 0}

    def fail_on_third_insert(conn: Any, cursor: Any, statement: str, *args: Any) -> None:
        if statement.startswith("INSERT INTO memories"):
            calls["n"] += 1
            if calls["n"] == 3:
                raise RuntimeError("disk on fire")

    event.listen(store.writer, "before_cursor_execute", fail_on_third_insert)
    with pytest.raises(RuntimeError, match="disk on fire"):
        store.add([mc(v) for v in random_z(rng, 5)])
    event.remove(store.writer, "before_cursor_execute", fail_on_third_insert)
    assert store.table_counts()["intersection"] == 1
    assert store.verify()  # the half-applied index was rebuilt from SQLite
    assert store.index.counts()["intersection"] == 1


def test_the_index_is_rebuilt_from_sqlite_at_start(open_store: Any, rng: Any) -> None:
    first = open_store()
    z = random_z(rng, 20)
    ids = [r.id for r in first.add([mc(v) for v in z]).results]
    first.delete(ids[0])
    first.close()
    second = open_store()
    assert second.index.counts()["intersection"] == 19 and second.verify()
    assert search(second, z[5], k=1) == [ids[5]]


def test_a_write_by_another_store_on_the_same_file_is_seen(open_store: Any, rng: Any) -> None:
    server = open_store()
    other = open_store()  # e.g. `telldrive memory seed --db` while the server runs
    z = random_z(rng)
    rid = other.add([mc(z)]).results[0].id
    assert search(server, z, k=1) == [rid]
    other.delete(rid)
    assert search(server, z, k=1) == []
    assert server.verify()


def test_hit_counts_persist(open_store: Any, rng: Any) -> None:
    store = open_store()
    z = random_z(rng)
    rid = store.add([mc(z)]).results[0].id
    for _ in range(3):
        search(store, z)
    store.close()
    reopened = open_store()
    record = reopened.get(rid)
    assert record.hit_count == 3 and record.last_hit_at is not None


def test_wrong_dims_per_scenario_are_configurable(open_store: Any) -> None:
    store = open_store(dims={"intersection": 4, "merge": 4, "highway": 4})
    store.add([mc([1, 0, 0, 0])])
    with pytest.raises(InvalidInput, match="expects 4"):
        store.add([mc([1.0] * DIM)])


def test_deleting_an_unknown_id_neither_writes_nor_rebuilds(open_store: Any, rng: Any) -> None:
    store = open_store()
    store.add([mc(random_z(rng))])
    rebuilds = store.rebuilds
    with pytest.raises(NotFound):
        store.delete(12345)
    assert store.rebuilds == rebuilds and store.status()["generation"] == 1
    assert store.rebuilds == rebuilds  # status() found the index current


def test_a_dump_loads_into_an_empty_store_as_the_same_store(
    open_store: Any, rng: Any, tmp_path: Path
) -> None:
    """``dump()`` then ``load_dump()`` elsewhere (another machine's run dir): the same records,
    ids, vectors, hit counts and lessons, so retrieval and eviction go on alike; a store that
    holds records refuses it, and a bad dump is refused naming what is wrong."""
    src = open_store(capacity=3)
    zs = [random_z(rng) for _ in range(4)]
    ids = [r.id for r in src.add([mc(z, reward=float(i)) for i, z in enumerate(zs[:3])]).results]
    src.delete(ids[0])  # ids are not 1..n
    ids += [r.id for r in src.add([mc(zs[3], reward=3.0)]).results]
    search(src, zs[1], k=1)  # a hit that eviction will read
    src.add_lesson(LessonCreate(scenario="intersection", kind="constraint", text="wait less"))
    data = json.loads(json.dumps(src.dump()))  # through JSON, as a file carries it
    dst = open_store(db_path=str(tmp_path / "copy.sqlite3"), capacity=3)
    assert dst.load_dump(data) == 3
    assert dst.list_memories(None, 10, 0) == src.list_memories(None, 10, 0)
    assert dst.lessons(None, None) == src.lessons(None, None)
    # the next write evicts the same record on both: of the ones never hit, the least
    # recently used (restored times and hit counts decide, not the load's)
    new = random_z(rng)
    assert dst.add([mc(new)]).evicted == src.add([mc(new)]).evicted == [ids[2]]
    for z in [*zs[1:], new]:
        assert search(dst, z) == search(src, z)
    # nothing stored is overwritten
    with pytest.raises(InvalidInput, match="load into an empty store"):
        dst.load_dump(data)
    empty = open_store(db_path=str(tmp_path / "empty.sqlite3"))
    with pytest.raises(InvalidInput, match="format"):
        empty.load_dump({"memories": []})
    bad = json.loads(json.dumps(data))
    bad["memories"][0]["z"] = [0.0, 1.0]
    with pytest.raises(InvalidInput, match=r"memories\[0\]\.z"):
        empty.load_dump(bad)
    assert empty.table_counts()["intersection"] == 0
