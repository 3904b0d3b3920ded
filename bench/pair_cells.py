"""Pair finished grid cells episode for episode, across experiments: a row with fewer test
episodes (the DiLu-like LLM row, experiments/paper-llm.yaml) against every method's same
episodes in the full grid.

    python bench/pair_cells.py --a bench/results/paper-grid-llm/cells/intersection/teacher-only \\
        --b bench/results/paper-grid/cells/intersection [--key final|heldout]

``--a`` is one method's folder (its ``seed*/result.json``); ``--b`` a scenario's folder (each
method in it) or one method's. Both must have tested on the same seeds (``final.seed``); the
pairs are the first n episodes, n the shorter of the two. Every seed of a method in ``--b`` is
paired with ``--a``'s one seed (its test episodes are the same for every seed). Prints one
Markdown table: each method's success on those episodes (95% Wilson interval) and the paired
difference a - b with its 95% interval (normal approximation)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from telldrive.teachers.loop import mean_ci95, wilson  # noqa: E402


def results(method_dir: Path) -> list[dict[str, Any]]:
    return [json.loads(p.read_text()) for p in sorted(method_dir.glob("seed*/result.json"))]


def outcomes(runs: list[dict[str, Any]], key: str) -> list[tuple[int, str]]:
    """(test seed, outcome letters) of each finished seed that has them."""
    out = []
    for r in runs:
        test = r.get(key) or {}
        if test.get("outcomes"):
            out.append((int(test["seed"]), str(test["outcomes"])))
    return out


def rate(letters: list[str]) -> str:
    k = sum(x.count("s") for x in letters)
    n = sum(len(x) for x in letters)
    lo, hi = wilson(k, n)
    return f"{100 * k / n:.1f}% [{100 * lo:.1f}, {100 * hi:.1f}] of {n}"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--a", type=Path, required=True, help="one method's cells (seed*/)")
    ap.add_argument("--b", type=Path, required=True, help="a scenario's or a method's cells")
    ap.add_argument("--key", choices=["final", "heldout"], default="final")
    args = ap.parse_args()
    a = outcomes(results(args.a), args.key)
    if len(a) != 1:
        print(
            f"--a {args.a}: expected one finished seed with {args.key} outcomes, found {len(a)}",
            file=sys.stderr,
        )
        return 2
    seed_a, mine = a[0]
    methods = (
        [args.b]
        if list(args.b.glob("seed*"))
        else sorted(p for p in args.b.iterdir() if p.is_dir())
    )
    print("| method (--b) | seeds | episodes paired | --b success | --a success | a - b |")
    print("|---|---|---|---|---|---|")
    for m in methods:
        theirs = outcomes(results(m), args.key)
        if not theirs:
            continue
        if any(s != seed_a for s, _ in theirs):
            print(
                f"{m}: tested on seed {theirs[0][0]}, --a on {seed_a}: not the same episodes",
                file=sys.stderr,
            )
            return 2
        n = min(len(mine), *(len(x) for _, x in theirs))
        ours = [mine[:n]] * len(theirs)
        other = [x[:n] for _, x in theirs]
        d = [
            float(p == "s") - float(q == "s")
            for x, y in zip(ours, other, strict=True)
            for p, q in zip(x, y, strict=True)
        ]
        mean, (lo, hi) = mean_ci95(d)
        lo, hi = max(lo, -1.0), min(hi, 1.0)  # a difference of successes is within +-1
        print(
            f"| {m.name} | {len(theirs)} | {n} per seed | {rate(other)} | {rate([mine[:n]])} | "
            f"{100 * mean:+.1f} [{100 * lo:+.1f}, {100 * hi:+.1f}] |"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
