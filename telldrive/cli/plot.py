"""``telldrive plot``: learning curves of runs to a PNG."""

from __future__ import annotations

from pathlib import Path

import typer

from telldrive.cli.common import (
    fail,
)


def plot_cmd(
    runs: list[str] = typer.Argument(..., help="training run directories (or their log.jsonl)"),
    out: str = typer.Option("curves.png", "--out", help="the PNG to write"),
    force: bool = typer.Option(False, "--force", help="replace --out if it exists"),
) -> None:
    """Write the learning curves of one or more runs to a PNG (from their log.jsonl)."""
    from telldrive.plots import PlotError, plot_runs

    path = Path(out)
    if path.suffix.lower() != ".png":
        fail(f"--out: {out!r} must end in .png")
    if path.exists() and not force:
        fail(f"--out: {out!r} exists; pass --force to replace it")
    try:
        written = plot_runs([Path(r) for r in runs], path)
    except PlotError as exc:
        fail(str(exc))
    except OSError as exc:
        fail(f"--out: cannot write {out!r}: {exc.strerror or exc}")
    typer.echo(f"curves of {len(runs)} run(s): {written}")
