"""Trainer service settings: ``TELLDRIVE_TRAINER_*``; the token also from TELLDRIVE_API_TOKEN."""

from __future__ import annotations

import sys

from pydantic import Field, SecretStr

from telldrive.settings import ServiceSettings, settings_config, token_field

PREFIX = "TELLDRIVE_TRAINER_"


def _default_worker() -> list[str]:
    return [sys.executable, "-m", "telldrive.cli", "train"]


class Settings(ServiceSettings):
    model_config = settings_config(PREFIX)

    port: int = Field(default=8004, ge=1, le=65535, description="TCP port")
    api_token: SecretStr | None = token_field(PREFIX)
    runs_dir: str = Field(
        default="runs/service", description="one directory per run, and the state file runs.json"
    )
    registry: str | None = Field(
        default=None, description="model registry new best checkpoints go to; unset: none"
    )
    redis_url: str | None = Field(
        default=None,
        description="Redis to announce publications on, and the remote teacher's queue; "
        "unset: none",
    )
    teacher_url: str | None = Field(
        default=None,
        description="teacher service: runs with teacher remote send flagged evaluation episodes "
        "to its POST /reflect; unset: no reflection",
    )
    teacher_token: SecretStr | None = Field(
        default=None, description="bearer token for the teacher's /reflect (default: api_token)"
    )
    videos: int = Field(
        default=3,
        ge=0,
        description="each run records an evaluation episode of every new best checkpoint and "
        "keeps the newest this many (GET /runs/{id}/videos); 0: none",
    )
    max_parallel: int = Field(default=1, ge=1, description="runs at once; the others queue")
    max_steps: int = Field(default=10_000_000, ge=1, description="largest steps a run may ask")
    stop_grace_s: float = Field(
        default=30.0, gt=0.0, description="after SIGTERM, wait this long before SIGKILL [s]"
    )
    stop_runs_on_shutdown: bool = Field(
        default=True,
        description="on shutdown SIGTERM running workers (status stopped); false: leave them "
        "running and adopt them on the next start",
    )
    poll_s: float = Field(default=0.5, gt=0.0, description="how often workers are checked [s]")
    worker_command: list[str] = Field(
        default_factory=_default_worker,
        description="the command a run's arguments are appended to (JSON list)",
    )
