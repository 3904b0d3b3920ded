"""``telldrive experiment CONFIG.yaml``: the paper's comparison grid from one command."""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import typer

from telldrive.cli.common import fail


def _require_extras(methods: Sequence[str], train: bool) -> None:
    """Before any cell runs: the report's learning curves need matplotlib, training the SB3
    baselines needs Stable-Baselines3 and sb3-contrib (extras ``plots`` and ``baselines``)."""
    from telldrive.experiments.config import SB3
    from telldrive.extras import require

    if set(methods) - {"teacher-only"}:
        require("plots", "the experiment's learning curves")
    sb3 = sorted(set(methods) & set(SB3))
    if train and sb3:
        require("baselines", f"training {', '.join(sb3)}")


def experiment_cmd(
    config: Path = typer.Argument(..., help="experiment YAML (see experiments/*.yaml)"),
    jobs: int = typer.Option(0, "--jobs", "-j", help="cells in parallel (default: CPU cores)"),
    out: Path = typer.Option(Path("results"), "--out", help="results/<name>/ goes here"),
    check: bool = typer.Option(
        False, "--check", help="validate the config (and reach the LLM endpoint), list the grid"
    ),
    report_only: bool = typer.Option(
        False, "--report-only", help="write the table and figures from finished cells only"
    ),
    progress: bool = typer.Option(True, help="progress bar on stderr"),
) -> None:
    """Run methods x scenarios x seeds (resumable), then write table.md/csv and the figures."""
    from telldrive.experiments.config import ExperimentConfigError, load_config
    from telldrive.experiments.runner import is_finished, plan, run_grid
    from telldrive.experiments.teachers import preflight
    from telldrive.extras import MissingExtra

    if jobs < 0:
        fail(f"--jobs must be >= 1, got {jobs}")
    n_jobs = jobs or len(os.sched_getaffinity(0))
    try:
        cfg = load_config(config)
        exp_dir, grid = plan(cfg, out)
        if not report_only and {"teacher-only", "la-ppo"} & set(cfg.methods):
            preflight(cfg.teacher)
    except ExperimentConfigError as exc:
        fail(f"{config}: {exc}")
    try:
        _require_extras(cfg.methods, train=not report_only)
    except MissingExtra as exc:
        fail(str(exc))
    if check:
        steps = sum(c.steps for c in grid)
        typer.echo(f"{cfg.name}: {len(grid)} cells, {steps} training steps in all -> {exp_dir}")
        for c in grid:
            state = "finished" if is_finished(exp_dir, c) else "to run"
            typer.echo(f"  {c.key:45s} {c.steps:>8d} steps  {state}")
        return
    if report_only:
        from telldrive.experiments.report import write_report

        if not exp_dir.exists():
            fail(f"--report-only: {exp_dir} does not exist (no cell has run)")

        written = write_report(cfg, exp_dir, grid)
        typer.echo("\n".join(str(p) for p in written.values()))
        return
    outcome = run_grid(cfg, out, n_jobs, progress=progress, config_path=config)
    typer.echo((outcome.exp_dir / "table.md").read_text())
    typer.echo(
        f"{len(outcome.done)} cells run, {len(outcome.skipped)} skipped (finished earlier), "
        f"{len(outcome.failed)} failed, {len(outcome.interrupted)} interrupted; "
        f"outputs in {outcome.exp_dir}"
    )
    if outcome.exit_code:
        raise typer.Exit(outcome.exit_code)
