"""The trainer service's own checks of a run request (its bodies are client-facing, in
``telldrive.schemas``), and the TrainConfig a request becomes."""

from __future__ import annotations

from pydantic import ValidationError

from services.trainer.settings import Settings
from telldrive.rl.config import TrainConfig
from telldrive.schemas import RUN_OPTIONAL, RunRequest, RunStatus
from telldrive.validation import one_line

STATUSES: tuple[RunStatus, ...] = ("queued", "running", "finished", "failed", "stopped")
DONE: frozenset[str] = frozenset({"finished", "failed", "stopped"})


def train_config(request: RunRequest, settings: Settings) -> TrainConfig:
    """The run's whole TrainConfig: the request's overrides of the defaults, and the service's
    own settings (the remote teacher's Redis, its /reflect URL, the LLM endpoint resolved from
    the service's environment, never its key). What the worker trains, from its config.json.
    Raises ``ValidationError`` (or ``LLMConfigError`` for the service's LLM settings)."""
    fields = {n: getattr(request, n) for n in RUN_OPTIONAL if getattr(request, n) is not None}
    remote = request.algo == "la-ppo" and request.teacher == "remote"
    if request.algo == "la-ppo" and request.teacher == "llm":
        from telldrive.teachers.llm import run_settings

        fields |= run_settings(request.llm_base_url, request.llm_model)
    return TrainConfig(
        scenario=request.scenario,
        algo=request.algo,
        teacher=request.teacher,
        teacher_redis_url=settings.redis_url if remote else None,
        reflect_url=settings.teacher_url if remote else None,
        steps=request.steps,
        seed=request.seed,
        num_envs=request.num_envs,
        env_config=request.env_config,
        teacher_params=request.teacher_params,
        **fields,
    )


def refusal(request: RunRequest, settings: Settings) -> str | None:
    """Why the request cannot run, naming the field: an env config key the scenario does not
    have, or what TrainConfig checks across fields (rollout_steps >= num_envs, ...); None when
    it can. A 422 now rather than a failed run later."""
    from telldrive.driving import ConfigError, check_config

    try:
        check_config(request.scenario, request.env_config)
    except ConfigError as exc:
        return f"env_config: {exc}"
    try:
        cfg = train_config(request, settings)
    except ValidationError as exc:
        return one_line(exc)
    from telldrive.rl.envs import probe_env

    try:
        probe_env(cfg).close()
    except ValueError as exc:
        return f"env_config: {exc}"
    return None


def preload() -> None:
    """What the first ``refusal`` would otherwise pay for, done at start-up: the training
    modules (torch, highway-env, numba) imported and one env of each scenario built, which loads
    the simulator's compiled kernels (from numba's cache; ``telldrive kernels`` fills it)."""
    from telldrive.names import SCENARIOS
    from telldrive.rl.envs import probe_env

    for scenario in SCENARIOS:
        probe_env(TrainConfig(scenario=scenario)).close()
