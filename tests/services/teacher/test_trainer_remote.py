"""The trainer guided by the teacher service over its queue (real redis-server, real workers)."""

from __future__ import annotations

import json
from pathlib import Path

from services.teacher.settings import Settings
from telldrive.rl import TrainConfig
from telldrive.rl.trainer import Trainer
from tests.services.teacher.helpers import RedisServer, workers


def tiny(redis_url: str, **kw: object) -> TrainConfig:
    return TrainConfig(
        scenario="intersection",
        algo="la-ppo",
        teacher="remote",
        teacher_redis_url=redis_url,
        steps=30,
        num_envs=1,
        rollout_steps=30,
        batch_size=16,
        epochs=1,
        eval_every=30,
        eval_episodes=1,
        teacher_fraction=1.0,
        env_config={"duration": 8},
        **kw,  # type: ignore[arg-type]
    )


def train_record(run: Path) -> dict:
    lines = [json.loads(x) for x in (run / "log.jsonl").read_text().splitlines()]
    return next(r for r in lines if r["type"] == "train")


def test_la_ppo_takes_its_advice_from_the_teacher_queue(
    redis_server: RedisServer, tmp_path: Path
) -> None:
    settings = Settings(redis_url=redis_server.url, consumer_prefix="t", block_ms=20)
    with workers(settings, n=2) as w:
        Trainer(tiny(redis_server.url), tmp_path, progress=False).train()
    rec = train_record(tmp_path)
    assert rec["teacher_coverage"] == 1.0 and rec["teacher_misses"] == 0
    assert w.count("answered") == 30  # one advice request per collected state
    assert "kl_to_teacher" in rec


def test_without_workers_the_run_completes_with_every_advice_masked(
    redis_server: RedisServer, tmp_path: Path
) -> None:
    cfg = tiny(redis_server.url, advice_deadline_s=1.5)
    state = Trainer(cfg, tmp_path, progress=False).train()
    assert state.global_step == 30
    rec = train_record(tmp_path)
    assert rec["teacher_coverage"] == 0.0 and rec["teacher_misses"] == 30
