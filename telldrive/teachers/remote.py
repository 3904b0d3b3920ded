"""RemoteTeacher: the Teacher protocol over the Redis Streams queue, for the trainer.

``advise(scenes)`` publishes one request per scene to ``teacher:requests`` and waits until the
workers have stored every result, or the deadline passes: an answer that has not arrived by
then is None (the trainer masks it out), as is one the workers dead-lettered.
"""

from __future__ import annotations

import time
from typing import Any

from telldrive import queues
from telldrive.schemas import Advice, Scene


class RemoteTeacher:
    name = "remote"

    def __init__(
        self,
        redis_url: str | None = None,
        deadline_s: float = 30.0,
        poll_s: float = 0.002,
        redis: Any = None,
    ) -> None:
        if redis is None:
            if redis_url is None:
                raise ValueError("give redis_url or a redis client")
            import redis as redis_py

            redis = redis_py.Redis.from_url(redis_url)
        self.redis = redis
        self.deadline_s = deadline_s
        self.poll_s = poll_s
        self.missed = 0  # answers not there by the deadline, or dead-lettered
        self._ready = False

    def close(self) -> None:
        self.redis.close()

    def advise(self, scenes: list[Scene]) -> list[Advice | None]:
        """One Advice per scene, in order; None where no answer came before the deadline."""
        if not scenes:
            return []
        if not self._ready:
            queues.ensure_group(self.redis)
            self._ready = True
        deadline = time.monotonic() + self.deadline_s
        ids = queues.publish(self.redis, scenes)
        out: list[Advice | None] = [None] * len(ids)
        waiting = list(range(len(ids)))
        delay = self.poll_s
        while waiting:
            results = queues.fetch_results(self.redis, [ids[i] for i in waiting])
            still = []
            for i, r in zip(waiting, results, strict=True):
                if r is None:
                    still.append(i)
                else:
                    out[i] = r.advice
            waiting = still
            if not waiting or time.monotonic() >= deadline:
                break
            time.sleep(min(delay, max(deadline - time.monotonic(), 0.0)))
            delay = min(delay * 2, 0.01)
        self.missed += sum(a is None for a in out)
        return out
