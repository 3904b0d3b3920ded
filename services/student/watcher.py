"""Hot reload: a Redis pub/sub subscriber on the registry channel, and an optional poller.

The subscriber subscribes first and then syncs every scenario once, so a version published
while it was (re)connecting is not missed. A message names the scenario that changed; anything
unreadable triggers a sync of all scenarios, which is cheap (a pointer read per scenario).
"""

from __future__ import annotations

import asyncio
import json
import logging

from services.student.metrics import StudentMetrics
from services.student.serving import ModelSet
from services.student.views import record_reloads

log = logging.getLogger("telldrive.student")


async def sync(
    models: ModelSet, metrics: StudentMetrics, scenarios: list[str] | None, retry: bool = True
) -> None:
    results = await asyncio.to_thread(models.sync, scenarios, retry)
    record_reloads(metrics, models, results)


def _scenario(data: bytes | str, served: list[str]) -> list[str] | None:
    try:
        scenario = json.loads(data).get("scenario")
    except (ValueError, AttributeError):
        return None
    return [scenario] if scenario in served else None


async def subscribe_forever(
    redis_url: str, channel: str, models: ModelSet, metrics: StudentMetrics
) -> None:
    import redis.asyncio as aioredis

    backoff = 0.2
    served: list[str] = [str(s) for s in models.settings.scenarios]
    while True:
        client = aioredis.Redis.from_url(redis_url)
        try:
            pubsub = client.pubsub()
            await pubsub.subscribe(channel)
            log.info("listening for models on %s %s", redis_url, channel)
            backoff = 0.2
            await sync(models, metrics, None, retry=False)
            async for message in pubsub.listen():
                if message.get("type") == "message":
                    await sync(models, metrics, _scenario(message["data"], served))
        except asyncio.CancelledError:
            raise
        except Exception as exc:  # redis down or restarting: retry; the old models keep serving
            log.warning("model channel: %s; retrying in %.1f s", exc, backoff)
            await asyncio.sleep(backoff)
            backoff = min(backoff * 2, 5.0)
        finally:
            await client.aclose()


async def poll_forever(every_s: float, models: ModelSet, metrics: StudentMetrics) -> None:
    while True:
        await asyncio.sleep(every_s)
        try:
            await sync(models, metrics, None, retry=False)
        except Exception:  # a broken registry must not kill the loop; the next round retries
            log.exception("polling the registry failed")
