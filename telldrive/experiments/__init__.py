"""Experiments: methods x scenarios x seeds, in parallel, resumable, with the paper's outputs.

``telldrive experiment CONFIG.yaml`` (``docs/experiments.md``): the config is
:class:`ExperimentConfig`, the grid runs in :func:`run_grid`, the table and figures come from
:func:`write_report`.
"""

from telldrive.experiments.config import (
    METHODS,
    ExperimentConfig,
    ExperimentConfigError,
    cells,
    load_config,
    parse_config,
)
from telldrive.experiments.report import write_report
from telldrive.experiments.runner import plan, run_grid

__all__ = [
    "METHODS",
    "ExperimentConfig",
    "ExperimentConfigError",
    "cells",
    "load_config",
    "parse_config",
    "plan",
    "run_grid",
    "write_report",
]
