"""``telldrive publish CHECKPOINT --scenario S``: put a checkpoint into the model registry.

The checkpoint is validated (it loads, it is for that scenario), copied to the scenario's next
version and the scenario's CURRENT pointer is replaced atomically; with ``--redis-url`` the
running students are told at once (else they pick it up on ``POST /models/reload``). Publishing
by hand always publishes; ``--success-rate`` (and ``--mean-return``) record the checkpoint's
evaluation, else the evaluation the checkpoint records of itself (``meta.json`` ``eval``), which
the trainer's automatic publishing must then match or beat.
"""

from __future__ import annotations

import os

import typer

from telldrive.cli.common import fail
from telldrive.schemas import SCENARIOS

#: Same variables as the student service reads, so both sides agree by default.
REGISTRY_ENV = "TELLDRIVE_STUDENT_REGISTRY"
REDIS_ENV = "TELLDRIVE_STUDENT_REDIS_URL"


def publish_cmd(
    checkpoint: str = typer.Argument(..., help="checkpoint directory (model.safetensors + meta)"),
    scenario: str = typer.Option(..., "--scenario", help="intersection, merge or highway"),
    registry_dir: str | None = typer.Option(
        None, "--registry", help=f"registry directory (default: ${REGISTRY_ENV} or ./models)"
    ),
    redis_url: str | None = typer.Option(
        None, "--redis-url", help=f"announce on Redis (default: ${REDIS_ENV}, if set)"
    ),
    success_rate: float | None = typer.Option(
        None, "--success-rate", help="record its evaluation success rate (0..1)"
    ),
    mean_return: float | None = typer.Option(
        None, "--mean-return", help="record its evaluation mean return (with --success-rate)"
    ),
) -> None:
    """Publish a checkpoint as the scenario's next model version (students hot-reload it)."""
    from telldrive import registry

    if scenario not in SCENARIOS:
        fail(f"--scenario: unknown scenario {scenario!r}; expected one of {', '.join(SCENARIOS)}")
    root = registry_dir or os.environ.get(REGISTRY_ENV) or "models"
    url = redis_url or os.environ.get(REDIS_ENV) or None
    if mean_return is not None and success_rate is None:
        fail("--mean-return needs --success-rate")
    try:
        score = None if success_rate is None else registry.Score(success_rate, mean_return)
        if score is None:
            score, note = registry.checkpoint_score(checkpoint)
            typer.echo(note, err=True)
        pointer = registry.publish(checkpoint, root, scenario, redis_url=url, score=score)
    except registry.AnnounceError as exc:
        typer.echo(f"warning: {exc}", err=True)
        pointer = exc.pointer
    except registry.RegistryError as exc:
        fail(str(exc))
        return
    previous = f" (was v{pointer.previous})" if pointer.previous is not None else ""
    typer.echo(
        f"published {scenario} v{pointer.version}{previous} in "
        f"{registry.version_dir(root, scenario, pointer.version)}"
    )
