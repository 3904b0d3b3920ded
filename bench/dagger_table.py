"""The DAgger runs of ``bench/dagger.py`` as one Markdown table: success per iteration, each
seed's and pooled over the seeds (95% Wilson interval), default and held-out traffic.

    python bench/dagger_table.py bench/results/dagger/rule [bench/results/dagger/predictive ...]

Each folder holds ``seed*/result.json``, as ``bench/dagger.py --log`` writes them.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from telldrive.teachers.loop import wilson  # noqa: E402


def pooled(letters: list[str]) -> str:
    s = "".join(letters)
    n, k = len(s), s.count("s")
    lo, hi = wilson(k, n)
    return (
        f"{100 * k / n:.1f}% [{100 * lo:.1f}, {100 * hi:.1f}] ({n}), "
        f"{100 * s.count('c') / n:.0f}% / {100 * s.count('t') / n:.0f}%"
    )


def table(folder: Path) -> list[str]:
    runs = [json.loads(p.read_text()) for p in sorted(folder.glob("seed*/result.json"))]
    if not runs:
        raise SystemExit(f"{folder}: no seed*/result.json")
    teacher = runs[0]["setup"]["teacher"]
    depth = min(len(r["iterations"]) for r in runs)
    seeds = ", ".join(str(r["seed"]) for r in runs)
    observed = runs[0]["setup"].get("env_config")
    shown = f", observation `{json.dumps(observed)}`" if observed else ", the default observation"
    lines = [
        f"### {teacher} teacher: {len(runs)} seeds ({seeds}){shown}",
        "",
        "| iteration | driven by | labelled states (mean) | student's own actions = labels "
        "| test success, each seed | pooled test: success, crash / timeout | pooled held out |",
        "|---|---|---|---|---|---|---|",
    ]
    for i in range(depth):
        its = [r["iterations"][i] for r in runs]
        agree = [x["student_agrees_with_labels"] for x in its]
        shown = "-" if None in agree else f"{100 * sum(agree) / len(agree):.0f}%"
        each = " / ".join(f"{100 * x['final']['success_rate']:.0f}" for x in its)
        states = sum(x["labelled_total"] for x in its) / len(its)
        lines.append(
            f"| {i} | {its[0]['driven_by']} | {states:.0f} | {shown} | {each} | "
            f"{pooled([x['final']['outcomes'] for x in its])} | "
            f"{pooled([x['heldout']['outcomes'] for x in its])} |"
        )
    return [*lines, ""]


def main() -> int:
    if len(sys.argv) < 2:
        print(__doc__, file=sys.stderr)
        return 2
    for arg in sys.argv[1:]:
        print("\n".join(table(Path(arg))))
    return 0


if __name__ == "__main__":
    sys.exit(main())
