"""The header every benchmark result starts with: the command, the date, the machine and the
versions, so that a number in ``bench/results/`` says what produced it.

    from _report import header   # bench/ is the script's own folder
    lines = ["# Title", "", *header(), "", ...]
"""

from __future__ import annotations

import datetime as dt
import os
import platform
import shlex
import subprocess
import sys
from importlib import metadata
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("telldrive", "torch", "numpy", "highway-env", "gymnasium")


def command() -> str:
    """How the bench was run, from the repository root."""
    script = Path(sys.argv[0]).resolve()
    try:
        shown = str(script.relative_to(ROOT))
    except ValueError:
        shown = sys.argv[0]
    return shlex.join(["python", shown, *sys.argv[1:]])


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def git_commit() -> str:
    out = subprocess.run(
        ["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True, text=True
    )
    dirty = subprocess.run(
        ["git", "-C", str(ROOT), "status", "--porcelain", "--untracked-files=no"],
        capture_output=True,
        text=True,
    )
    commit = out.stdout.strip() or "unknown"
    return commit + (" with local changes" if dirty.stdout.strip() else "")


def versions() -> str:
    found = []
    for name in PACKAGES:
        try:
            found.append(f"{name} {metadata.version(name)}")
        except metadata.PackageNotFoundError:
            continue
    return f"Python {platform.python_version()}, " + ", ".join(found)


def header(line_end: str = "") -> list[str]:
    """``Command``, ``Date``, ``Machine`` (with the load average now) and ``Versions`` lines;
    ``line_end`` ends each (two spaces: a Markdown line break)."""
    load = os.getloadavg()[0]
    lines = [
        f"Command: `{command()}`",
        f"Date: {dt.datetime.now(dt.UTC):%Y-%m-%d %H:%M} UTC",
        f"Machine: {platform.machine()}, {os.cpu_count()} cores ({cpu_model()}), "
        f"1-min load average {load:.1f} at the start of the report",
        f"Versions: {versions()}; commit {git_commit()}",
    ]
    return [line + line_end for line in lines]


def write(path: Path | None, lines: list[str]) -> str:
    """The report's lines as one Markdown file at ``path`` (none: only printed), printed too;
    returns the text."""
    text = "\n".join(lines) + "\n"
    if path is not None:
        path.write_text(text)
    print(text)
    return text


def run_name(run: Path) -> str:
    """A training run's name in a table: its folder's name, or an experiment cell's run
    (``.../<method>/seed<k>/run``) by its method and seed."""
    if run.name == "run" and run.parent.name.startswith("seed"):
        return f"{run.parent.parent.name}/{run.parent.name}"
    return run.name


def paired_letters(x: str, base: str, seeds: range) -> list[str]:
    """Table cells for one policy's episodes ``x`` (outcome letters S, C, T, one per seed of
    ``seeds``) against ``base``'s on the same seeds: success [95% Wilson interval], crashes /
    timeouts, the paired difference with its 95% interval ("-" for the base itself), and the
    episodes that differ (``seed A>B``)."""
    from telldrive.experiments.report import _diff, paired_diff
    from telldrive.teachers.loop import wilson

    n, wins = len(x), x.count("S")
    lo, hi = wilson(wins, n)
    diff = paired_diff(
        [{"final": {"outcomes": x.lower()}}], [{"final": {"outcomes": base.lower()}}], "final"
    )
    differ = [f"{s} {a}>{b}" for s, a, b in zip(seeds, base, x, strict=True) if a != b]
    return [
        f"{100 * wins / n:.1f}% [{100 * lo:.1f}, {100 * hi:.1f}]",
        f"{x.count('C')} / {x.count('T')}",
        "-" if x is base else _diff(diff),
        ", ".join(differ) or "-",
    ]
