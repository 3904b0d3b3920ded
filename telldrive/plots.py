"""Learning curves of training runs as a PNG, from their ``log.jsonl`` (``telldrive plot``).

Four panels over env steps: training-episode return and success (per rollout) and evaluation
success rate and mean return (per evaluation), one line per run, labelled by the run's folder.
No server and no TensorBoard: the JSONL log that every run writes is enough.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

__all__ = ["PANELS", "PlotError", "plot_runs", "pyplot", "read_curves"]

#: (record type, key, panel title)
PANELS = (
    ("train", "ep_return", "training episodes: return"),
    ("train", "ep_success", "training episodes: success"),
    ("eval", "success_rate", "evaluation: success rate"),
    ("eval", "mean_return", "evaluation: mean return"),
)


class PlotError(ValueError):
    """A run that cannot be plotted; the message names it."""


def read_curves(run: Path) -> dict[tuple[str, str], list[tuple[float, float]]]:
    """``{(type, key): [(step, value), ...]}`` of one run directory (or its log.jsonl)."""
    log = run / "log.jsonl" if run.is_dir() else run
    if not log.is_file():
        raise PlotError(f"{str(run)!r} has no log.jsonl (is it a training run's directory?)")
    out: dict[tuple[str, str], list[tuple[float, float]]] = {}
    for line in log.read_text(errors="replace").splitlines():
        try:
            rec = json.loads(line)
        except ValueError:
            continue  # a line being written
        if not isinstance(rec, dict) or not isinstance(rec.get("step"), int | float):
            continue
        for kind, key, _ in PANELS:
            v = rec.get(key)
            if rec.get("type") == kind and isinstance(v, int | float) and not isinstance(v, bool):
                out.setdefault((kind, key), []).append((float(rec["step"]), float(v)))
    if not out:
        raise PlotError(f"{str(log)!r} holds no training or evaluation record yet")
    return out


def pyplot() -> Any:
    """matplotlib's pyplot on the headless Agg backend; :class:`PlotError` naming the extra
    when matplotlib is not installed."""
    from telldrive.extras import MissingExtra, require

    try:
        require("plots", "plotting")
    except MissingExtra as exc:
        raise PlotError(str(exc)) from None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_runs(runs: list[Path], out: Path, labels: list[str] | None = None) -> Path:
    """One PNG of the runs' curves at ``out``; ``PlotError`` if a run has nothing to plot."""
    curves = [read_curves(r) for r in runs]
    names = labels or [r.name if r.is_dir() else r.parent.name for r in runs]
    plt = pyplot()
    fig, axes = plt.subplots(2, 2, figsize=(11, 7), sharex=True)
    for ax, (kind, key, title) in zip(axes.ravel(), PANELS, strict=True):
        for name, c in zip(names, curves, strict=True):
            points = c.get((kind, key), [])
            if points:
                xs, ys = zip(*points, strict=True)
                ax.plot(xs, ys, marker="o" if kind == "eval" else None, ms=3, label=name)
        ax.set_title(title, fontsize=10)
        ax.grid(alpha=0.3)
        if key in ("ep_success", "success_rate"):
            ax.set_ylim(-0.02, 1.02)
    for ax in axes[1]:
        ax.set_xlabel("env steps")
    handles, texts = axes[1][0].get_legend_handles_labels()
    if not handles:
        handles, texts = axes[0][0].get_legend_handles_labels()
    fig.legend(handles, texts, loc="lower center", ncol=min(len(texts), 4), fontsize=9)
    fig.tight_layout(rect=(0, 0.06, 1, 1))
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
