"""Redis Streams helpers for the trainer -> teacher queue: names, publish, consume, ack, reclaim.

Delivery is at-least-once: a worker reads an entry with XREADGROUP, stores the result under the
request id, and only then XACKs. An entry whose consumer died stays pending and is handed to a
live consumer by XAUTOCLAIM; results are written with SET NX, so a redelivered request is
answered once. These helpers take a synchronous ``redis.Redis``; the teacher's async worker uses
the same names and encodings with ``redis.asyncio``.

Every consumer, in whatever process, counts what it did in the hash ``STATS`` (``answered``,
``duplicate``, ``reclaimed``, ``dead_letter``, ``invalid``); a result and its ``answered`` count are
written by one script (``STORE_RESULTS``), so ``answered`` is exactly the number of stored
results, even when a worker is killed.
"""

from __future__ import annotations

import uuid
from collections.abc import Sequence
from typing import Any, NamedTuple

from telldrive.schemas import QueueRequest, QueueResult, Scene

REQUESTS = "teacher:requests"
DEAD_LETTER = "teacher:requests:dead"
GROUP = "teacher"
RESULT_PREFIX = "teacher:result:"
#: Hash of entries handled by every consumer of the group, by outcome.
STATS = "teacher:stats"
#: Hash of the advice every teacher process gave (the service's /advise and every queue
#: consumer): ``advice:<source>``, ``fallback:<cause>``, ``latency_le:<bucket>`` (per-bucket
#: counts), ``latency_sum`` [s], ``latency_count``; services/teacher/shared.py.
ADVICE_STATS = "teacher:advice_stats"
#: KEYS = result keys..., STATS; ARGV = results..., ttl. SET NX each result, count the stored ones
#: as answered and the rest as duplicate, atomically; returns how many were stored.
STORE_RESULTS = """
local n = #KEYS - 1
local stored = 0
for i = 1, n do
  if redis.call('SET', KEYS[i], ARGV[i], 'NX', 'EX', ARGV[n + 1]) then stored = stored + 1 end
end
if stored > 0 then redis.call('HINCRBY', KEYS[n + 1], 'answered', stored) end
if n - stored > 0 then redis.call('HINCRBY', KEYS[n + 1], 'duplicate', n - stored) end
return stored
"""
#: The stream is trimmed to about this many entries (acknowledged entries need not stay).
STREAM_MAXLEN = 100_000
FIELD = "body"


class Entry(NamedTuple):
    entry_id: str
    body: bytes | str


def result_key(request_id: str) -> str:
    return RESULT_PREFIX + request_id


def new_request_id() -> str:
    return uuid.uuid4().hex


def encode_request(request: QueueRequest) -> dict[str, str]:
    return {FIELD: request.model_dump_json()}


def decode_request(body: bytes | str) -> QueueRequest:
    return QueueRequest.model_validate_json(body)


def decode_result(body: bytes | str) -> QueueResult:
    return QueueResult.model_validate_json(body)


def _str(x: Any) -> str:
    return x.decode() if isinstance(x, bytes) else str(x)


def entries(raw: Any) -> list[Entry]:
    """[(id, {field: value})] from XREADGROUP / XAUTOCLAIM into Entries (deleted ones skipped)."""
    out = []
    for entry_id, fields in raw or []:
        if not fields:  # XAUTOCLAIM of an entry deleted meanwhile
            continue
        body = fields.get(FIELD.encode(), fields.get(FIELD))
        out.append(Entry(_str(entry_id), body if body is not None else b""))
    return out


def ensure_group(redis: Any, stream: str = REQUESTS, group: str = GROUP) -> None:
    """Create the consumer group (and the stream) if missing."""
    from redis.exceptions import ResponseError

    try:
        redis.xgroup_create(stream, group, id="0", mkstream=True)
    except ResponseError as exc:
        if "BUSYGROUP" not in str(exc):
            raise


def publish(
    redis: Any,
    scenes: Sequence[Scene],
    stream: str = REQUESTS,
    request_ids: Sequence[str] | None = None,
) -> list[str]:
    """Queue one request per scene (one round trip); returns the request ids, in order."""
    ids = list(request_ids) if request_ids is not None else [new_request_id() for _ in scenes]
    pipe = redis.pipeline(transaction=False)
    for rid, scene in zip(ids, scenes, strict=True):
        body = encode_request(QueueRequest(request_id=rid, scene=scene))
        pipe.xadd(stream, body, maxlen=STREAM_MAXLEN, approximate=True)
    pipe.execute()
    return ids


def consume(
    redis: Any,
    consumer: str,
    count: int = 64,
    block_ms: int | None = 100,
    pending: bool = False,
    stream: str = REQUESTS,
    group: str = GROUP,
) -> list[Entry]:
    """Read new entries (or, with ``pending``, this consumer's own unacknowledged ones)."""
    raw = redis.xreadgroup(
        group, consumer, {stream: "0" if pending else ">"}, count=count, block=block_ms
    )
    return entries(raw[0][1]) if raw else []


def ack(redis: Any, entry_ids: Sequence[str], stream: str = REQUESTS, group: str = GROUP) -> int:
    return int(redis.xack(stream, group, *entry_ids)) if entry_ids else 0


def reclaim(
    redis: Any,
    consumer: str,
    min_idle_ms: int,
    count: int = 64,
    stream: str = REQUESTS,
    group: str = GROUP,
) -> list[Entry]:
    """Take over entries that other consumers read but did not ack for ``min_idle_ms``."""
    raw = redis.xautoclaim(stream, group, consumer, min_idle_ms, start_id="0-0", count=count)
    return entries(raw[1])


def stats(redis: Any) -> dict[str, int]:
    """What every consumer of the group handled so far, by outcome."""
    return {_str(k): int(v) for k, v in (redis.hgetall(STATS) or {}).items()}


def fetch_results(redis: Any, request_ids: Sequence[str]) -> list[QueueResult | None]:
    """Stored results for the request ids (None: not answered yet)."""
    if not request_ids:
        return []
    values = redis.mget([result_key(r) for r in request_ids])
    return [None if v is None else decode_result(v) for v in values]
