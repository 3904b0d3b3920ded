"""``telldrive kernels``: compile the simulator's numba kernels into numba's cache, and say
whether they run on this machine (``telldrive.driving.warm``, ``telldrive.driving.fast.kernel``)."""

from __future__ import annotations

import typer


def kernels_cmd() -> None:
    """Compile the batched simulator's kernels (or load them from numba's cache) and report
    whether they are on. `make setup` and the Docker image run it once, so that no training run
    and no service request pays for the compilation; the numpy code runs when they are off."""
    from telldrive.driving.fast import kernel
    from telldrive.driving.warm import warm_kernels

    seconds = warm_kernels()
    if kernel.enabled():
        typer.echo(
            f"kernels: on (dot variant {kernel.DOT_VARIANT}); compiled or loaded in {seconds:.1f} s"
        )
    else:
        typer.echo(f"kernels: off ({kernel.reason()}); the numpy code runs")
