"""The fast path for POST /decide and /decide/batch, in front of all of FastAPI.

For a decision of tens of microseconds the framework would be most of every request: FastAPI's
own ``__call__`` (checks for OpenTelemetry providers), its body-limit and error middleware, then
the routing, the request object and the response object (bench/decide_latency.py). So
``StudentApp.__call__`` (services/student/app.py) hands these two paths straight to ``answer``,
which calls the same functions as the FastAPI routes (decisions.py) and maps errors with the same
``errors.reply_for``; everything else, and everything when ``fast_path`` is off, goes through
FastAPI as usual. An exception that ``reply_for`` does not know (a bug) is logged and answered
500, as Starlette's error middleware would, then re-raised for the server to log.

What the fast path leaves out: FastAPI's native OpenTelemetry instrumentation of these two
paths (set ``fast_path`` off to trace them; the service's own Prometheus metrics count them).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from typing import NamedTuple

from starlette.types import Receive, Scope, Send

from services.student import errors
from services.student.decisions import BodyTooLarge, batch_json, decide_json
from services.student.metrics import StudentMetrics
from services.student.serving import ModelSet
from services.student.settings import Settings

log = logging.getLogger("telldrive.student")

JSON_HEADERS = [(b"content-type", b"application/json")]


class Parts(NamedTuple):
    """What the fast path reads per request (the same objects as ``app.state``'s)."""

    settings: Settings
    models: ModelSet
    metrics: StudentMetrics


def _decide(parts: Parts, raw: bytes, t0: float) -> bytes:
    return decide_json(parts.models, parts.metrics, raw, t0)


def _batch(parts: Parts, raw: bytes, t0: float) -> bytes:
    return batch_json(parts.models, parts.metrics, parts.settings.max_batch, raw, t0)


Handler = Callable[[Parts, bytes, float], bytes]
HANDLERS: dict[str, Handler] = {
    "/decide": _decide,
    "/decide/batch": _batch,
}


async def _read(scope: Scope, receive: Receive, limit: int) -> bytes | None:
    """The body; None if the client went away; BodyTooLarge past ``limit``."""
    for name, value in scope["headers"]:
        if name == b"content-length" and value.isdigit() and int(value) > limit:
            raise BodyTooLarge(f"body of {value.decode()} bytes is over the limit of {limit} bytes")
    chunks: list[bytes] = []
    size = 0
    while True:
        message = await receive()
        if message["type"] == "http.disconnect":
            return None
        chunk = message.get("body", b"")
        size += len(chunk)
        if size > limit:
            raise BodyTooLarge(f"body is over the limit of {limit} bytes")
        chunks.append(chunk)
        if not message.get("more_body", False):
            return chunks[0] if len(chunks) == 1 else b"".join(chunks)


async def answer(
    parts: Parts, handler: Handler, scope: Scope, receive: Receive, send: Send
) -> None:
    """One request of a fast path."""
    t0 = time.perf_counter()
    headers = JSON_HEADERS
    try:
        raw = await _read(scope, receive, parts.settings.max_body_bytes)
        if raw is None:
            return
        status, body = 200, handler(parts, raw, t0)
    except Exception as exc:
        reply = errors.reply_for(exc, parts.metrics)
        if reply is None:
            log.exception("unexpected error on %s", scope["path"])
            await send(
                {
                    "type": "http.response.start",
                    "status": 500,
                    "headers": [(b"content-type", b"text/plain; charset=utf-8")],
                }
            )
            await send({"type": "http.response.body", "body": b"Internal Server Error"})
            raise
        status, body, extra = reply
        headers = JSON_HEADERS + extra
    await send(
        {
            "type": "http.response.start",
            "status": status,
            "headers": [*headers, (b"content-length", str(len(body)).encode())],
        }
    )
    await send({"type": "http.response.body", "body": body})
