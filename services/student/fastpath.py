"""The ASGI fast path for POST /decide and /decide/batch, in front of FastAPI's routing.

Measured in the service process (bench/decide_latency.py, loopback): a raw ASGI reply takes
about 100 us, the same reply from a FastAPI route about 200 us. The decision itself is tens of
microseconds, so FastAPI's routing would be most of every request. This middleware answers the
two hot paths with the same functions the FastAPI routes use (decisions.py) and the same error
bodies (errors.reply_for); everything else goes on to FastAPI. It runs inside Starlette's
ServerErrorMiddleware, so an unexpected exception is still a logged 500, never a hang.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from starlette.types import ASGIApp, Receive, Scope, Send

from services.student import errors
from services.student.decisions import BodyTooLarge, batch_json, decide_json

JSON_HEADERS = [(b"content-type", b"application/json")]


def _decide(state: Any, raw: bytes, t0: float) -> bytes:
    return decide_json(state.models, state.metrics, raw, t0)


def _batch(state: Any, raw: bytes, t0: float) -> bytes:
    return batch_json(state.models, state.metrics, state.settings.max_batch, raw, t0)


HANDLERS: dict[str, Callable[[Any, bytes, float], bytes]] = {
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


class FastPath:
    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        handler = HANDLERS.get(scope["path"]) if scope["type"] == "http" else None
        if handler is None or scope["method"] != "POST":
            await self.app(scope, receive, send)
            return
        t0 = time.perf_counter()
        state = scope["app"].state
        headers = JSON_HEADERS
        try:
            raw = await _read(scope, receive, state.settings.max_body_bytes)
            if raw is None:
                return
            status, body = 200, handler(state, raw, t0)
        except Exception as exc:
            reply = errors.reply_for(exc, state.metrics)
            if reply is None:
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
