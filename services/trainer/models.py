"""Request and response bodies of the trainer service."""

from __future__ import annotations

from typing import Any, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)

from telldrive.rl.config import Algo, TeacherName, TrainConfig
from telldrive.schemas import ScenarioName

RunStatus = Literal["queued", "running", "finished", "failed", "stopped"]
STATUSES: tuple[RunStatus, ...] = ("queued", "running", "finished", "failed", "stopped")
DONE: frozenset[str] = frozenset({"finished", "failed", "stopped"})


def _default(name: str) -> str:
    return f"default {TrainConfig.model_fields[name].default} (TrainConfig)"


#: the fields a request may leave out, then TrainConfig's defaults
OPTIONAL = ("rollout_steps", "batch_size", "epochs", "eval_every", "eval_episodes", "guide_prob")


class RunRequest(BaseModel):
    """A training run: the arguments of ``telldrive train``."""

    model_config = ConfigDict(extra="forbid")

    scenario: ScenarioName
    algo: Algo = "la-ppo"
    teacher: TeacherName = Field(
        default="rule",
        description="la-ppo teacher: rule (in-process), remote (the teacher service's queue, "
        "on the trainer's redis_url) or llm (an OpenAI-compatible endpoint, in the worker: "
        "llm_base_url, llm_model; the key from the service's environment, never the request)",
    )
    llm_base_url: str | None = Field(
        default=None,
        max_length=2000,
        pattern=r"^https?://\S+$",
        description="teacher llm: the endpoint, ending before /chat/completions (default: the "
        "service's TELLDRIVE_LLM_BASE_URL)",
    )
    llm_model: str | None = Field(
        default=None,
        min_length=1,
        max_length=200,
        pattern=r"^\S+$",
        description="teacher llm: the model name (default: the service's TELLDRIVE_LLM_MODEL)",
    )
    steps: int = Field(default=100_000, ge=1, description="total env steps")
    seed: int = Field(default=0, ge=0)
    env_config: dict[str, Any] = Field(default_factory=dict, description="env overrides")
    num_envs: int = Field(default=2, ge=1, le=64)
    rollout_steps: int | None = Field(default=None, ge=2, description=_default("rollout_steps"))
    batch_size: int | None = Field(default=None, ge=1, description=_default("batch_size"))
    epochs: int | None = Field(default=None, ge=1, description=_default("epochs"))
    eval_every: int | None = Field(default=None, ge=1, description=_default("eval_every"))
    eval_episodes: int | None = Field(default=None, ge=1, description=_default("eval_episodes"))
    guide_prob: float | None = Field(
        default=None, ge=0.0, le=1.0, description=_default("guide_prob")
    )

    @field_validator("env_config")
    @classmethod
    def _json_only(cls, value: dict[str, Any]) -> dict[str, Any]:
        import json

        try:
            json.dumps(value, allow_nan=False)
        except ValueError as exc:
            raise ValueError(f"not JSON-serializable: {exc}") from None
        return value

    @model_validator(mode="after")
    def _known_env_keys(self) -> RunRequest:
        from telldrive.driving import ConfigError, check_config

        try:
            check_config(self.scenario, self.env_config)
        except ConfigError as exc:
            raise ValueError(f"env_config: {exc}") from None
        return self

    @model_validator(mode="after")
    def _a_valid_config(self) -> RunRequest:
        """What TrainConfig checks across fields (rollout_steps >= num_envs, ...): a 422 now,
        not a failed run later. The remote teacher's Redis is the service's own setting."""
        fields = {n: getattr(self, n) for n in OPTIONAL if getattr(self, n) is not None}
        try:
            TrainConfig(
                scenario=self.scenario,
                algo=self.algo,
                teacher=self.teacher,
                teacher_redis_url="redis://service" if self.teacher == "remote" else None,
                steps=self.steps,
                seed=self.seed,
                num_envs=self.num_envs,
                **fields,
            )
        except ValidationError as exc:
            err = exc.errors()[0]
            where = ".".join(str(p) for p in err["loc"])
            text = str(err["msg"]).removeprefix("Value error, ")
            raise ValueError(f"{where}: {text}" if where else text) from None
        return self

    @model_validator(mode="after")
    def _llm_options(self) -> RunRequest:
        given = [n for n in ("llm_base_url", "llm_model") if getattr(self, n) is not None]
        if given and self.teacher != "llm":
            raise ValueError(f"{given[0]}: only with teacher 'llm' (teacher is {self.teacher!r})")
        return self

    def cli_args(self) -> list[str]:
        """The ``telldrive train`` options of this request (no --out, --env-config, ...)."""
        args = [
            f"--scenario={self.scenario}",
            f"--algo={self.algo}",
            f"--teacher={self.teacher}",
            f"--steps={self.steps}",
            f"--seed={self.seed}",
            f"--num-envs={self.num_envs}",
        ]
        for name in OPTIONAL:
            value = getattr(self, name)
            if value is not None:
                args.append(f"--{name.replace('_', '-')}={value}")
        if self.llm_base_url is not None:
            args.append(f"--llm-base-url={self.llm_base_url}")
        if self.llm_model is not None:
            args.append(f"--llm-model={self.llm_model}")
        return args


class Progress(BaseModel):
    steps_done: int = 0
    steps: int
    fraction: float = 0.0
    iterations: int = 0
    best_success: float | None = None
    published_version: str | None = None
    latest_eval: dict[str, Any] | None = None
    latest_train: dict[str, Any] | None = None
    reflect: dict[str, Any] | None = Field(
        default=None,
        description="flagged evaluation episodes sent to the teacher's /reflect: reflect_flagged, "
        "_skipped, _sent, _failed, _lessons (the run's final count once it ends)",
    )


class RunBase(BaseModel):
    """What a run is; the stored record and the public view both extend it."""

    id: str
    status: RunStatus
    request: RunRequest
    out: str
    created_at: float
    started_at: float | None = None
    finished_at: float | None = None
    pid: int | None = None
    returncode: int | None = None
    stop_requested: bool = False
    error: str | None = None


class Video(BaseModel):
    """A recorded evaluation episode of a new best checkpoint (``telldrive train --videos``)."""

    name: str = Field(description="file name, e.g. best-step00000200-merge-seed10000.mp4")
    url: str = Field(description="where to GET it: /runs/{id}/videos/{name}")
    media_type: str = Field(description="video/mp4 or image/gif")
    step: int | None = Field(description="the training step of the checkpoint it shows")
    size_bytes: int
    modified: float = Field(description="Unix time the file was written")


class RunView(RunBase):
    progress: Progress | None = None
