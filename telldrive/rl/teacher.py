"""The teacher a run is guided by, from its config: the rule-based expert (the offline
default), the predictive expert (``telldrive.teachers.predictive``), the teacher service's
queue (``remote``) or an OpenAI-compatible LLM in-process."""

from __future__ import annotations

from typing import Any

from telldrive.rl.config import TrainConfig
from telldrive.teachers import RuleTeacher, Teacher


def make_teacher(cfg: TrainConfig) -> Teacher:
    if cfg.teacher == "llm":
        from telldrive.teachers.llm import LLMTeacher, llm_config

        # Answer within the trainer's own deadline; what misses it is masked out.
        extra: dict[str, Any] = {}
        if cfg.llm_prompt is not None:
            extra["prompt_version"] = cfg.llm_prompt
        if cfg.llm_max_tokens is not None:
            extra["max_tokens"] = cfg.llm_max_tokens
        return LLMTeacher(
            llm_config(cfg.llm_base_url, cfg.llm_model, **extra),
            deadline_s=max(cfg.advice_deadline_s - 1, 0.5),
        )
    if cfg.teacher == "remote":
        from telldrive.teachers.remote import RemoteTeacher

        # Answer within the trainer's own deadline; what misses it is masked out.
        return RemoteTeacher(cfg.teacher_redis_url, deadline_s=max(cfg.advice_deadline_s - 1, 0.5))
    if cfg.teacher == "predictive":
        from telldrive.rl.envs import train_env_config
        from telldrive.teachers.params import RuleParams
        from telldrive.teachers.predictive import PredictiveTeacher

        return PredictiveTeacher(
            env_config=train_env_config(cfg), params=RuleParams(**cfg.teacher_params)
        )
    if cfg.teacher_params:
        from telldrive.teachers.params import RuleParams

        return RuleTeacher(params=RuleParams(**cfg.teacher_params))
    return RuleTeacher()
