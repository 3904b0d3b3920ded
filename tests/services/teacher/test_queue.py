"""The queue against a real redis-server: at-least-once delivery, answered exactly once."""

from __future__ import annotations

from typing import Any

import pytest
import redis

from services.teacher.settings import Settings
from telldrive import queues
from telldrive.schemas import Advice, QueueResult
from telldrive.teachers import RuleTeacher, Teacher
from telldrive.teachers.remote import RemoteTeacher
from tests.services.teacher.helpers import RedisServer, all_scenes, load_scene, wait_for, workers


def settings(server: RedisServer, **kw: Any) -> Settings:
    kw.setdefault("block_ms", 20)
    kw.setdefault("claim_idle_ms", 100)
    return Settings(redis_url=server.url, consumer_prefix=kw.pop("prefix", "test"), **kw)


def pending(server: RedisServer) -> int:
    return int(server.client.xpending(queues.REQUESTS, queues.GROUP)["pending"])


@pytest.fixture
def r(redis_server: RedisServer) -> redis.Redis:
    """The server's client, with the workers' consumer group made."""
    queues.ensure_group(redis_server.client)
    return redis_server.client


def test_remote_teacher_gets_one_advice_per_scene_from_two_workers(
    redis_server: RedisServer,
) -> None:
    scenes = list(all_scenes().values()) * 20
    teacher = RemoteTeacher(redis_server.url, deadline_s=20)
    assert isinstance(teacher, Teacher)
    with workers(settings(redis_server), n=2) as w:
        advice = teacher.advise(scenes)
    expected = [a.action for a in RuleTeacher().advise(scenes)]
    assert [a.action if a else None for a in advice] == expected
    assert w.count("answered") == len(scenes) and pending(redis_server) == 0
    teacher.close()


def test_remote_teacher_returns_none_at_its_deadline_without_workers(
    redis_server: RedisServer,
) -> None:
    teacher = RemoteTeacher(redis_server.url, deadline_s=0.2)
    assert teacher.advise([load_scene("highway")]) == [None]
    assert teacher.missed == 1


def test_entry_of_a_worker_killed_between_read_and_ack_is_answered_once(
    redis_server: RedisServer, r: redis.Redis
) -> None:
    (rid,) = queues.publish(r, [load_scene("intersection")])
    taken = queues.consume(r, "dead-worker", count=10)  # read, then "killed": never acked
    assert len(taken) == 1 and pending(redis_server) == 1
    with workers(settings(redis_server)) as w:
        wait_for(lambda: pending(redis_server) == 0)
    (result,) = queues.fetch_results(r, [rid])
    assert result is not None and result.advice is not None and result.advice.source == "rule"
    assert w.count("reclaimed") == 1 and w.count("answered") == 1
    assert queues.stats(r) == {"reclaimed": 1, "answered": 1}  # shared by every process


def test_a_stored_but_unacked_result_is_not_answered_again(
    redis_server: RedisServer, r: redis.Redis
) -> None:
    scene = load_scene("merge")
    (rid,) = queues.publish(r, [scene])
    queues.consume(r, "dead-worker")
    first = RuleTeacher().advise_one(scene).model_copy(update={"reasoning": "the first answer"})
    r.set(queues.result_key(rid), QueueResult(request_id=rid, advice=first).model_dump_json())
    with workers(settings(redis_server)) as w:  # the dead worker stored, then died before XACK
        wait_for(lambda: pending(redis_server) == 0)
    (result,) = queues.fetch_results(r, [rid])
    assert result is not None and result.advice is not None
    assert result.advice.reasoning == "the first answer"
    assert w.count("duplicate") == 1 and w.count("answered") == 0
    assert queues.stats(r) == {"reclaimed": 1, "duplicate": 1}


def test_a_restarted_consumer_answers_its_own_pending_entries_first(
    redis_server: RedisServer, r: redis.Redis
) -> None:
    ids = queues.publish(r, [load_scene("highway")] * 3)
    queues.consume(r, "same-0", count=10)  # the previous life of consumer "same-0"
    with workers(settings(redis_server, prefix="same", claim_idle_ms=600_000)):
        wait_for(lambda: all(x is not None for x in queues.fetch_results(r, ids)))
    assert pending(redis_server) == 0


def test_entry_delivered_too_often_goes_to_the_dead_letter_stream(
    redis_server: RedisServer, r: redis.Redis
) -> None:
    (rid,) = queues.publish(r, [load_scene("intersection")])
    (entry,) = queues.consume(r, "crashy-1")
    r.xclaim(queues.REQUESTS, queues.GROUP, "crashy-2", 0, [entry.entry_id])  # 2nd delivery
    with workers(settings(redis_server, max_deliveries=2)) as w:
        wait_for(lambda: r.xlen(queues.DEAD_LETTER) == 1)
        wait_for(lambda: pending(redis_server) == 0)
    (result,) = queues.fetch_results(r, [rid])
    assert result is not None and result.advice is None and "dead-lettered" in (result.error or "")
    assert w.count("dead_letter") == 1
    teacher = RemoteTeacher(redis=r, deadline_s=0.5)
    assert teacher.advise([]) == []


def test_an_unreadable_entry_is_dead_lettered_and_the_rest_answered(
    redis_server: RedisServer, r: redis.Redis
) -> None:
    r.xadd(queues.REQUESTS, {queues.FIELD: "{not json"})
    ids = queues.publish(r, [load_scene("merge")] * 2)
    with workers(settings(redis_server)) as w:
        wait_for(lambda: all(x is not None for x in queues.fetch_results(r, ids)))
        wait_for(lambda: pending(redis_server) == 0)
    assert r.xlen(queues.DEAD_LETTER) == 1 and w.count("invalid") == 1
    assert all(isinstance(x.advice, Advice) for x in queues.fetch_results(r, ids) if x)
