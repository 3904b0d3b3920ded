"""The ``telldrive`` command: one module per command group, registered here.

- ``common``: what every command shares (``fail``, the scenario and env-config options, the
  result table, the in-process LLM teacher's options);
- ``evaluate`` (``eval``, ``scene``), ``train``, ``plot``, ``serve``, ``student`` (``publish``),
  ``up``, ``experiment``, ``memory`` (``memory seed``), ``teacher`` (``teacher worker``).

Only the launch commands (``serve``, ``up``, ``teacher worker``) import a service.
"""

from __future__ import annotations

import typer

from telldrive.cli.evaluate import eval_cmd, scene_cmd
from telldrive.cli.experiment import experiment_cmd
from telldrive.cli.kernels import kernels_cmd
from telldrive.cli.memory import memory_app
from telldrive.cli.plot import plot_cmd
from telldrive.cli.serve import serve_cmd
from telldrive.cli.student import publish_cmd
from telldrive.cli.teacher import teacher_app
from telldrive.cli.train import train_cmd
from telldrive.cli.up import up_cmd

app = typer.Typer(
    name="telldrive",
    help=(
        "TeLL-Drive: an LLM teacher (or the offline rule-based expert) guides a PPO student "
        "to drive in highway-env; the student then drives alone, in milliseconds.\n\n"
        "Scenarios: intersection (unprotected left turn), merge (high-speed ramp merge), "
        "highway (four-lane adaptive cruise)."
    ),
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
# the order of `telldrive --help`
app.add_typer(memory_app, name="memory")
app.command("publish")(publish_cmd)
app.command("up")(up_cmd)
app.add_typer(teacher_app, name="teacher")
app.command("experiment")(experiment_cmd)
app.command("eval")(eval_cmd)
app.command("scene")(scene_cmd)
app.command("train")(train_cmd)
app.command("plot")(plot_cmd)
app.command("serve")(serve_cmd)
app.command("kernels")(kernels_cmd)


def main() -> None:
    app()


__all__ = ["app", "main"]
