"""The Memory Repository: SQLite (the source of truth) plus the in-RAM cosine index.

Consistency: every write runs in one ``BEGIN IMMEDIATE`` transaction that also bumps the
``generation`` row, under a process-wide lock that the index shares. The index applies the
write as it goes; if the transaction fails, the index is marked stale and rebuilt from SQLite
before its next use. Before every search and write, the store compares the generation in SQLite
with the one its index reflects: a write by another process (a second server, ``telldrive
memory seed --db``) triggers a rebuild, so every process reads what was committed.

Near-duplicates: a record whose similarity to an existing record of the same scenario and action
is at least ``dedup_similarity`` updates that record instead of adding one.

Eviction (capacity per scenario, 0 = unlimited): least useful first, i.e. fewest hits, then
least recently used (the latest of creation, near-duplicate update and last hit), then the
oldest id. Hit counts are kept in RAM and reach SQLite at every ``flush_hits()`` (the memory
service calls it every ``hit_flush_s``), before every write (so eviction sees them) and at
``close()``: a crash loses at most the hit counts since the last flush, never a record.

The memory service (``services/memory``) serves this store over HTTP; a trainer can hold one
in-process on its own SQLite file.
"""

from __future__ import annotations

import logging
import sqlite3
import threading
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from datetime import UTC, datetime
from typing import Any, NamedTuple

import numpy as np
from sqlalchemy import Engine, create_engine, delete, event, func, select, text
from sqlalchemy.orm import Session

from telldrive.memory.config import StoreConfig
from telldrive.memory.index import ScenarioIndex, VectorIndex, normalize
from telldrive.memory.models import Base, Lesson, Memory, Meta
from telldrive.schemas import (
    SCENARIOS,
    LessonCreate,
    LessonPublic,
    LessonUpdate,
    MemoryCreate,
    MemoryPage,
    MemoryPublic,
    MemoryWriteResponse,
    MemoryWriteResult,
    Scene,
    SearchHit,
    SearchRequest,
    SearchResponse,
)

log = logging.getLogger("telldrive.memory")

#: ``MemoryStore.dump()``'s format tag.
DUMP_FORMAT = "telldrive-memory/1"
_MEMORY_COLUMNS = tuple(c.name for c in Memory.__table__.columns)
_LESSON_COLUMNS = tuple(c.name for c in Lesson.__table__.columns)


class InvalidInput(ValueError):
    """Input that validates as JSON but not against the store (a 422)."""


class NotFound(LookupError):
    """No record with that id (a 404)."""


class Prepared(NamedTuple):
    item: MemoryCreate
    z: np.ndarray  # float32, as sent
    unit: np.ndarray  # z / ||z||
    scene_text: str


def _engine(config: StoreConfig, immediate: bool) -> Engine:
    engine = create_engine(
        f"sqlite:///{config.db_path}",
        connect_args={"timeout": config.busy_timeout_s, "check_same_thread": False},
    )
    busy_ms = int(config.busy_timeout_s * 1000)

    @event.listens_for(engine, "connect")
    def _on_connect(dbapi_conn: Any, _record: Any) -> None:
        # We issue BEGIN ourselves (SQLAlchemy's pysqlite recipe): pysqlite's own transaction
        # handling would start writers as deferred and fail on the lock upgrade under contention.
        dbapi_conn.isolation_level = None
        cur = dbapi_conn.cursor()
        cur.execute(f"PRAGMA busy_timeout={busy_ms}")
        cur.execute("PRAGMA journal_mode=WAL")
        cur.execute(f"PRAGMA synchronous={config.synchronous}")
        cur.close()

    @event.listens_for(engine, "begin")
    def _on_begin(conn: Any) -> None:
        conn.exec_driver_sql("BEGIN IMMEDIATE" if immediate else "BEGIN")

    return engine


def _dt(t: float) -> datetime:
    return datetime.fromtimestamp(t, UTC)


class MemoryStore:
    """Open with ``open()`` (creates tables, builds the index), close with ``close()``."""

    def __init__(self, config: StoreConfig) -> None:
        self.config = config
        self._lock = threading.RLock()
        self._pending_hits: dict[int, tuple[int, float]] = {}
        self._generation: int | None = None  # None: the index must be rebuilt
        self.dims: dict[str, int] = {}
        self.index = VectorIndex({})
        self.rebuilds = 0
        self._writer: Engine | None = None
        self._reader: Engine | None = None
        self._probe: sqlite3.Connection | None = None  # autocommit, used under the lock

    # --- lifecycle -----------------------------------------------------------------------------

    def open(self) -> MemoryStore:
        dims: dict[str, int] = {str(k): v for k, v in self.config.dims.items()}
        if len(dims) < len(SCENARIOS):
            from telldrive.driving.scene import FEATURE_DIM

            dims = {s: dims.get(s, FEATURE_DIM) for s in SCENARIOS}
        self.dims = dims
        self.index = VectorIndex(dims)
        self._writer = _engine(self.config, immediate=True)
        self._reader = _engine(self.config, immediate=False)
        with self._writer.begin() as conn:
            Base.metadata.create_all(conn)
            conn.execute(
                text("INSERT OR IGNORE INTO store_meta (key, value) VALUES ('generation', 0)")
            )
        self._probe = sqlite3.connect(
            self.config.db_path,
            timeout=self.config.busy_timeout_s,
            isolation_level=None,
            check_same_thread=False,
        )
        with self._lock:
            self._sync()
        return self

    def close(self) -> None:
        if self._writer is None:
            return
        try:
            self.flush_hits()
        finally:
            if self._probe is not None:
                self._probe.close()
                self._probe = None
            self._writer.dispose()
            if self._reader is not None:
                self._reader.dispose()
            self._writer = self._reader = None

    @property
    def writer(self) -> Engine:
        if self._writer is None:
            raise RuntimeError("the memory store is not open")
        return self._writer

    @property
    def reader(self) -> Engine:
        if self._reader is None:
            raise RuntimeError("the memory store is not open")
        return self._reader

    # --- index consistency -------------------------------------------------------------------

    @staticmethod
    def _read_generation(s: Session) -> int:
        return int(s.execute(select(Meta.value).where(Meta.key == "generation")).scalar_one())

    def _rebuild(self, s: Session, generation: int) -> None:
        rows = s.execute(select(Memory.id, Memory.scenario, Memory.action, Memory.z)).all()
        grouped: dict[str, list[Any]] = {sc: [] for sc in self.dims}
        skipped = 0
        for row in rows:
            if row.scenario in grouped and len(row.z) == 4 * self.dims[row.scenario]:
                grouped[row.scenario].append(row)
            else:
                skipped += 1
        if skipped:
            log.warning("index: %d records skipped (unknown scenario or vector length)", skipped)
        index = VectorIndex(self.dims)
        for sc, group in grouped.items():
            if not group:
                continue
            mat = np.frombuffer(b"".join(r.z for r in group), dtype=np.float32)
            mat = mat.reshape(len(group), self.dims[sc])
            norms = np.linalg.norm(mat, axis=1, keepdims=True)
            index.scenarios[sc] = ScenarioIndex.from_arrays(
                np.array([r.id for r in group], dtype=np.int64),
                (mat / np.where(norms > 0, norms, 1.0)).astype(np.float32),
                [r.action for r in group],
            )
        self.index = index
        self._generation = generation
        self.rebuilds += 1

    def _sync_in(self, s: Session) -> int:
        generation = self._read_generation(s)
        if generation != self._generation:
            self._rebuild(s, generation)
        return generation

    def _sync(self) -> None:
        # The cheap check first (one statement on a held connection, ~20 us against ~300 us for
        # a session); the rebuild reads the generation again inside its own snapshot.
        if self._probe is not None and self._generation is not None:
            row = self._probe.execute(
                "SELECT value FROM store_meta WHERE key = 'generation'"
            ).fetchone()
            if row is not None and int(row[0]) == self._generation:
                return
        with Session(self.reader) as s, s.begin():
            self._sync_in(s)

    @contextmanager
    def _write(self) -> Iterator[Session]:
        """One write transaction under the lock; bumps the generation; the index follows it."""
        with self._lock:
            flushed = dict(self._pending_hits)
            try:
                with Session(self.writer) as s, s.begin():
                    generation = self._sync_in(s)
                    self._flush_hits_in(s, flushed)
                    s.execute(
                        text("UPDATE store_meta SET value = :g WHERE key = 'generation'"),
                        {"g": generation + 1},
                    )
                    yield s
            except NotFound:
                raise  # raised before the index was touched: it still matches the table
            except BaseException:
                self._generation = None  # the index may hold the rolled-back write
                raise
            self._generation = generation + 1
            for rid, (n, _t) in flushed.items():
                left = self._pending_hits[rid][0] - n if rid in self._pending_hits else 0
                if left > 0:
                    self._pending_hits[rid] = (left, self._pending_hits[rid][1])
                else:
                    self._pending_hits.pop(rid, None)

    # --- hit counts ----------------------------------------------------------------------------

    @staticmethod
    def _flush_hits_in(s: Session, hits: dict[int, tuple[int, float]]) -> None:
        if hits:
            s.execute(
                text(
                    "UPDATE memories SET hit_count = hit_count + :n, "
                    "last_hit_at = max(coalesce(last_hit_at, 0), :t) WHERE id = :id"
                ),
                [{"id": rid, "n": n, "t": t} for rid, (n, t) in hits.items()],
            )

    def flush_hits(self) -> int:
        """Write pending hit counts to SQLite; returns how many records they touched."""
        with self._lock:
            hits = dict(self._pending_hits)
            if not hits:
                return 0
            with Session(self.writer) as s, s.begin():
                self._flush_hits_in(s, hits)
            for rid in hits:
                self._pending_hits.pop(rid, None)
            return len(hits)

    def take_hits(self) -> dict[int, tuple[int, float]]:
        """Hand over the hit counts not yet written (record id: (hits, latest hit time)) and
        forget them here: a worker process that searched this file on another store's behalf
        gives them to that store (``add_hits``), which writes them as its own."""
        with self._lock:
            hits = dict(self._pending_hits)
            self._pending_hits.clear()
            return hits

    def add_hits(self, hits: dict[int, tuple[int, float]]) -> None:
        """Count hits made elsewhere (``take_hits``) as this store's own pending ones."""
        with self._lock:
            for rid, (n, t) in hits.items():
                m, u = self._pending_hits.get(rid, (0, 0.0))
                self._pending_hits[rid] = (m + n, max(t, u))

    def discard_hits(self) -> int:
        """Forget the hit counts not yet written (searches since the last flush), so that a
        read-only use (a test of a teacher on this memory) leaves the file as it found it;
        returns how many records they touched."""
        with self._lock:
            n = len(self._pending_hits)
            self._pending_hits.clear()
            return n

    # --- validation -----------------------------------------------------------------------------

    def vector(
        self, scenario: str, z: Sequence[float], where: str = ""
    ) -> tuple[np.ndarray, np.ndarray]:
        """(z as float32, z / ||z||), or InvalidInput naming what is wrong."""
        dim = self.dims[scenario]
        if len(z) != dim:
            raise InvalidInput(f"{where}z has length {len(z)}; scenario {scenario!r} expects {dim}")
        with np.errstate(over="ignore"):  # an overflow to inf is refused by normalize
            arr = np.asarray(z, dtype=np.float32)
        try:
            return arr, normalize(arr)
        except ValueError as exc:
            raise InvalidInput(f"{where}{exc}") from None

    @staticmethod
    def _scene_key(scene: Scene) -> tuple[list[float], str]:
        from telldrive.driving import describe_scene, scene_features

        return scene_features(scene).tolist(), describe_scene(scene)

    def prepare(self, item: MemoryCreate, where: str = "") -> Prepared:
        z: Sequence[float] | None = item.z
        scene_text = item.scene_text
        if item.scene is not None and (z is None or scene_text is None):
            scene_z, scene_words = self._scene_key(item.scene)
            z = scene_z if z is None else z
            scene_text = scene_words if scene_text is None else scene_text
        assert z is not None and scene_text is not None  # MemoryCreate guarantees it
        arr, unit = self.vector(item.scenario, z, where)
        return Prepared(item, arr, unit, scene_text)

    # --- memories ------------------------------------------------------------------------------

    def add(self, items: Sequence[MemoryCreate]) -> MemoryWriteResponse:
        """Write records in one transaction (all or nothing), deduplicating and evicting."""
        where = (lambda i: f"items[{i}]: ") if len(items) > 1 else (lambda i: "")
        prepared = [self.prepare(item, where(i)) for i, item in enumerate(items)]
        threshold = self.config.dedup_similarity
        results: list[MemoryWriteResult] = []
        evicted: list[int] = []
        with self._write() as s:
            now = time.time()
            touched: set[str] = set()
            for p in prepared:
                item, ix = p.item, self.index[p.item.scenario]
                touched.add(item.scenario)
                fields = {
                    "z": p.z.tobytes(),
                    "scene_text": p.scene_text,
                    "action": item.action,
                    "reasoning": item.reasoning,
                    "reward": item.reward,
                    "crashed": item.crashed,
                    "omega": item.omega,
                    "source": item.source,
                    "seed": item.seed,
                    "episode": item.episode,
                    "updated_at": now,
                }
                match = ix.best_match(p.unit, item.action)
                if match is not None and match[1] >= threshold:
                    rid, sim = match
                    row = s.get(Memory, rid)
                    assert row is not None, "index and table disagree"
                    for key, value in fields.items():
                        setattr(row, key, value)
                    ix.replace(rid, p.unit, item.action)
                    results.append(MemoryWriteResult(id=rid, status="updated", similarity=sim))
                else:
                    row = Memory(scenario=item.scenario, created_at=now, hit_count=0, **fields)
                    s.add(row)
                    s.flush()
                    ix.add(row.id, p.unit, item.action)
                    results.append(MemoryWriteResult(id=row.id, status="created"))
            for scenario in sorted(touched):
                evicted += self._evict(s, scenario)
        if evicted:
            gone = set(evicted)
            results = [
                r.model_copy(update={"status": "evicted"})
                if r.id in gone and r.status == "created"
                else r
                for r in results
            ]
        return MemoryWriteResponse(results=results, evicted=evicted)

    def _evict(self, s: Session, scenario: str) -> list[int]:
        capacity, ix = self.config.capacity, self.index[scenario]
        excess = len(ix) - capacity
        if capacity == 0 or excess <= 0:
            return []
        s.flush()
        last_used = func.max(Memory.updated_at, func.coalesce(Memory.last_hit_at, 0.0))
        victims = list(
            s.execute(
                select(Memory.id)
                .where(Memory.scenario == scenario)
                .order_by(Memory.hit_count, last_used, Memory.id)
                .limit(excess)
            ).scalars()
        )
        s.execute(delete(Memory).where(Memory.id.in_(victims)))
        for rid in victims:
            ix.remove(rid)
            self._pending_hits.pop(rid, None)
        return victims

    def _public(self, row: Any) -> MemoryPublic:
        """A Memory object or a Core row of the memories table."""
        n, t = self._pending_hits.get(row.id, (0, None))
        last_hit = row.last_hit_at if t is None else max(row.last_hit_at or 0.0, t)
        return MemoryPublic(
            id=row.id,
            scenario=row.scenario,
            z=np.frombuffer(row.z, dtype=np.float32).tolist(),
            scene_text=row.scene_text,
            action=row.action,
            reasoning=row.reasoning,
            reward=row.reward,
            crashed=row.crashed,
            omega=row.omega,
            source=row.source,
            seed=row.seed,
            episode=row.episode,
            created_at=_dt(row.created_at),
            updated_at=_dt(row.updated_at),
            last_hit_at=None if last_hit is None else _dt(last_hit),
            hit_count=row.hit_count + n,
        )

    def get(self, record_id: int) -> MemoryPublic:
        with Session(self.reader) as s, s.begin():
            row = s.get(Memory, record_id)
            if row is None:
                raise NotFound(f"no memory with id {record_id}")
            return self._public(row)

    def delete(self, record_id: int) -> None:
        with self._write() as s:
            row = s.get(Memory, record_id)
            if row is None:
                raise NotFound(f"no memory with id {record_id}")
            scenario = row.scenario
            s.delete(row)
            s.flush()
            if scenario in self.index.scenarios:
                self.index[scenario].remove(record_id)
            self._pending_hits.pop(record_id, None)

    def list_memories(self, scenario: str | None, limit: int, offset: int) -> MemoryPage:
        query = select(Memory).order_by(Memory.id)
        count = select(func.count()).select_from(Memory)
        if scenario is not None:
            query = query.where(Memory.scenario == scenario)
            count = count.where(Memory.scenario == scenario)
        with Session(self.reader) as s, s.begin():
            rows = s.execute(query.limit(limit).offset(offset)).scalars().all()
            total = int(s.execute(count).scalar_one())
            items = [self._public(r) for r in rows]
        return MemoryPage(items=items, total=total, limit=limit, offset=offset)

    def search(self, request: SearchRequest) -> SearchResponse:
        scenario = request.target_scenario
        z = request.z if request.z is not None else None
        if z is None:
            assert request.scene is not None
            z, _ = self._scene_key(request.scene)
        _, unit = self.vector(scenario, z)
        with self._lock:
            self._sync()
            found = self.index[scenario].search(unit, request.k, request.min_similarity)
            now = time.time()
            for rid, _sim in found:
                n, _t = self._pending_hits.get(rid, (0, now))
                self._pending_hits[rid] = (n + 1, now)
        if not found:
            return SearchResponse(scenario=scenario, k=request.k, hits=[])
        # Core rows, not ORM objects: a third of the search time at 1e3 records went to the ORM.
        table = Memory.__table__
        with self.reader.connect() as conn:
            query = select(table).where(table.c.id.in_([rid for rid, _ in found]))
            rows = {r.id: r for r in conn.execute(query)}
        hits = [
            SearchHit(similarity=sim, memory=self._public(rows[rid]))
            for rid, sim in found
            if rid in rows  # deleted since the index answered
        ]
        return SearchResponse(scenario=scenario, k=request.k, hits=hits)

    # --- exact copies ----------------------------------------------------------------------------

    def dump(self) -> dict[str, Any]:
        """Every memory and lesson, every column (vectors as float lists, hit counts flushed
        first), as JSON-ready data: a compact, exact copy of the store that ``load_dump`` writes
        back into an empty one with the same ids, times and hit counts, so that retrieval and
        eviction go on as they would have."""
        self.flush_hits()
        with Session(self.reader) as s, s.begin():
            memories = s.execute(select(Memory).order_by(Memory.id)).scalars().all()
            lessons = s.execute(select(Lesson).order_by(Lesson.id)).scalars().all()
            out: dict[str, Any] = {"format": DUMP_FORMAT, "memories": [], "lessons": []}
            for m in memories:
                row = {c: getattr(m, c) for c in _MEMORY_COLUMNS}
                row["z"] = np.frombuffer(m.z, dtype=np.float32).tolist()
                out["memories"].append(row)
            for les in lessons:
                out["lessons"].append({c: getattr(les, c) for c in _LESSON_COLUMNS})
        return out

    def load_dump(self, data: dict[str, Any]) -> int:
        """Write ``dump()``'s data into this store, which must hold no record (nothing stored
        is overwritten); returns the number of memories written. ``InvalidInput`` names what
        does not fit: another format, an unknown column, a vector of the wrong length."""
        if not isinstance(data, dict) or data.get("format") != DUMP_FORMAT:
            raise InvalidInput(f"format: expected {DUMP_FORMAT!r}, a MemoryStore.dump()")
        memories, lessons = data.get("memories", []), data.get("lessons", [])
        rows: list[Memory] = []
        for i, row in enumerate(memories):
            if set(row) != set(_MEMORY_COLUMNS):
                raise InvalidInput(f"memories[{i}]: columns must be {', '.join(_MEMORY_COLUMNS)}")
            if row["scenario"] not in self.dims:
                raise InvalidInput(f"memories[{i}].scenario: unknown {row['scenario']!r}")
            z = np.asarray(row["z"], dtype=np.float32)
            if z.shape != (self.dims[row["scenario"]],):
                raise InvalidInput(
                    f"memories[{i}].z: expected {self.dims[row['scenario']]} values, got {z.size}"
                )
            rows.append(Memory(**{**row, "z": z.tobytes()}))
        lesson_rows = []
        for i, row in enumerate(lessons):
            if set(row) != set(_LESSON_COLUMNS):
                raise InvalidInput(f"lessons[{i}]: columns must be {', '.join(_LESSON_COLUMNS)}")
            lesson_rows.append(Lesson(**row))
        with self._write() as s:
            held = s.execute(select(func.count()).select_from(Memory)).scalar_one()
            held += s.execute(select(func.count()).select_from(Lesson)).scalar_one()
            if held:
                raise InvalidInput(
                    f"{self.config.db_path} holds {held} records: load into an empty store"
                )
            s.add_all([*rows, *lesson_rows])
        with self._lock:
            self._generation = None  # the index is rebuilt from the table before its next use
        return len(rows)

    # --- health -----------------------------------------------------------------------------------

    def table_counts(self) -> dict[str, int]:
        with Session(self.reader) as s, s.begin():
            rows = s.execute(select(Memory.scenario, func.count()).group_by(Memory.scenario)).all()
        counts = dict.fromkeys(self.dims, 0)
        counts.update({sc: int(n) for sc, n in rows})
        return counts

    def status(self) -> dict[str, Any]:
        with self._lock:
            self._sync()
            indexed = self.index.counts()
            generation = self._generation
        table = self.table_counts()
        return {
            "records": table,
            "indexed": indexed,
            "consistent": table == indexed,
            "generation": generation,
            "capacity": self.config.capacity,
        }

    def verify(self) -> bool:
        """The index holds exactly the table's ids, per scenario (tests, diagnostics)."""
        with self._lock, Session(self.reader) as s, s.begin():
            self._sync_in(s)
            rows = s.execute(select(Memory.id, Memory.scenario)).all()
            table: dict[str, set[int]] = {sc: set() for sc in self.dims}
            for rid, sc in rows:
                table.setdefault(sc, set()).add(rid)
            return all(self.index[sc].ids() == table.get(sc, set()) for sc in self.dims)

    # --- lessons ---------------------------------------------------------------------------------

    @staticmethod
    def _lesson(row: Lesson) -> LessonPublic:
        return LessonPublic(
            id=row.id,
            scenario=row.scenario,  # type: ignore[arg-type]
            kind=row.kind,  # type: ignore[arg-type]
            text=row.text,
            episode=row.episode,
            active=row.active,
            created_at=_dt(row.created_at),
            updated_at=_dt(row.updated_at),
        )

    @staticmethod
    def _check_lesson(scenario: str, kind: str, text: str) -> None:
        """A constraint lesson that carries a rule-parameter change must name a known parameter
        and a value within its bounds (``telldrive.teachers.params``)."""
        if kind != "constraint":
            return
        from telldrive.teachers.params import InvalidLesson, parse_param_lesson

        try:
            parse_param_lesson(scenario, text)  # type: ignore[arg-type]
        except InvalidLesson as exc:
            log.warning("lesson refused: %s", exc)
            raise InvalidInput(f"text: {exc}") from exc

    def add_lesson(self, lesson: LessonCreate) -> LessonPublic:
        self._check_lesson(lesson.scenario, lesson.kind, lesson.text)
        now = time.time()
        with Session(self.writer) as s, s.begin():
            row = Lesson(**lesson.model_dump(), created_at=now, updated_at=now)
            s.add(row)
            s.flush()
            return self._lesson(row)

    def lessons(self, scenario: str | None, active: bool | None) -> list[LessonPublic]:
        query = select(Lesson).order_by(Lesson.id)
        if scenario is not None:
            query = query.where(Lesson.scenario == scenario)
        if active is not None:
            query = query.where(Lesson.active == active)
        with Session(self.reader) as s, s.begin():
            return [self._lesson(r) for r in s.execute(query).scalars()]

    def update_lesson(self, lesson_id: int, update: LessonUpdate) -> LessonPublic:
        changes = update.model_dump(exclude_none=True)
        with Session(self.writer) as s, s.begin():
            row = s.get(Lesson, lesson_id)
            if row is None:
                raise NotFound(f"no lesson with id {lesson_id}")
            self._check_lesson(
                row.scenario, changes.get("kind", row.kind), changes.get("text", row.text)
            )
            for key, value in changes.items():
                setattr(row, key, value)
            row.updated_at = time.time()
            s.flush()
            return self._lesson(row)
