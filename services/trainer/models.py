"""The trainer service's own checks of a run request (its bodies are client-facing, in
``telldrive.schemas``), and the ``telldrive train`` command a request becomes."""

from __future__ import annotations

from pydantic import ValidationError

from telldrive.rl.config import TrainConfig
from telldrive.schemas import RunRequest, RunStatus

STATUSES: tuple[RunStatus, ...] = ("queued", "running", "finished", "failed", "stopped")
DONE: frozenset[str] = frozenset({"finished", "failed", "stopped"})
#: the fields a request may leave out, then TrainConfig's defaults
OPTIONAL = ("rollout_steps", "batch_size", "epochs", "eval_every", "eval_episodes", "guide_prob")


def refusal(request: RunRequest) -> str | None:
    """Why the request cannot run, naming the field: an env config key the scenario does not
    have, or what TrainConfig checks across fields (rollout_steps >= num_envs, ...); None when
    it can. A 422 now rather than a failed run later."""
    from telldrive.driving import ConfigError, check_config

    try:
        check_config(request.scenario, request.env_config)
    except ConfigError as exc:
        return f"env_config: {exc}"
    fields = {n: getattr(request, n) for n in OPTIONAL if getattr(request, n) is not None}
    try:
        TrainConfig(
            scenario=request.scenario,
            algo=request.algo,
            teacher=request.teacher,
            # the remote teacher's Redis is the service's own setting
            teacher_redis_url="redis://service" if request.teacher == "remote" else None,
            steps=request.steps,
            seed=request.seed,
            num_envs=request.num_envs,
            **fields,
        )
    except ValidationError as exc:
        err = exc.errors()[0]
        where = ".".join(str(p) for p in err["loc"])
        text = str(err["msg"]).removeprefix("Value error, ")
        return f"{where}: {text}" if where else text
    return None


def cli_args(request: RunRequest) -> list[str]:
    """The ``telldrive train`` options of a request (no --out, --env-config, ...)."""
    args = [
        f"--scenario={request.scenario}",
        f"--algo={request.algo}",
        f"--teacher={request.teacher}",
        f"--steps={request.steps}",
        f"--seed={request.seed}",
        f"--num-envs={request.num_envs}",
    ]
    for name in OPTIONAL:
        value = getattr(request, name)
        if value is not None:
            args.append(f"--{name.replace('_', '-')}={value}")
    if request.llm_base_url is not None:
        args.append(f"--llm-base-url={request.llm_base_url}")
    if request.llm_model is not None:
        args.append(f"--llm-model={request.llm_model}")
    return args
