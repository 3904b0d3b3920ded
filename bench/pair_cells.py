"""Pair finished grid cells episode for episode, across experiments: a row with fewer test
episodes (the DiLu-like LLM row, experiments/paper-llm.yaml) against every method's same
episodes in the full grid.

    python bench/pair_cells.py --a bench/results/paper-grid-llm/cells/intersection/teacher-only \\
        --b bench/results/paper-grid/cells/intersection [--key final|heldout]

``--a`` is one method's folder (its ``seed*/result.json``); ``--b`` a scenario's folder (each
method in it) or one method's. Both must have tested on the same seeds (``final.seed``); the
pairs are the first n episodes, n the shorter of the two. Every seed of a method in ``--b`` is
paired with ``--a``'s one seed (its test episodes are the same for every seed); where ``--a``
has several seeds, a method of ``--b`` with as many is paired seed for seed (``seed0`` with
``seed0``: two trained methods, each seed's test against the other's), and a method with one
cell (the deterministic teacher) with each of them. Prints one
Markdown table: each method's success on those episodes (95% Wilson interval; crash / timeout)
and the paired difference a - b with its 95% interval (normal approximation), as the
experiment's report writes them."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from telldrive.experiments.report import _diff, _pooled, _rate, paired_diff  # noqa: E402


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


def tests(letters: list[str], key: str) -> list[dict[str, Any]]:
    """Outcome strings as the report's cells (no seed: paired in the order given)."""
    return [{key: {"outcomes": x}} for x in letters]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--a", type=Path, required=True, help="one method's cells (seed*/)")
    ap.add_argument("--b", type=Path, required=True, help="a scenario's or a method's cells")
    ap.add_argument("--key", choices=["final", "heldout"], default="final")
    args = ap.parse_args()
    a = outcomes(results(args.a), args.key)
    if not a:
        print(f"--a {args.a}: no finished seed with {args.key} outcomes", file=sys.stderr)
        return 2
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
        if len(a) > 1 and len(theirs) == 1:
            theirs = theirs * len(a)  # a deterministic method's one cell against each seed
        if len(a) > 1 and len(theirs) != len(a):
            print(
                f"{m}: {len(theirs)} finished seeds against --a's {len(a)}: "
                "pairing seed for seed needs as many",
                file=sys.stderr,
            )
            return 2
        mine = a if len(a) > 1 else a * len(theirs)
        if any(s != t for (s, _), (t, _) in zip(mine, theirs, strict=True)):
            print(
                f"{m}: tested on seed {theirs[0][0]}, --a on {mine[0][0]}: not the same episodes",
                file=sys.stderr,
            )
            return 2
        n = min(*(len(x) for _, x in mine), *(len(x) for _, x in theirs))
        ours = tests([x[:n] for _, x in mine], args.key)
        other = tests([x[:n] for _, x in theirs], args.key)
        shown = ours[:1] if len(a) == 1 else ours
        seeds = len(results(m))
        print(
            f"| {m.name} | {seeds} | {n} per seed | {_rate(_pooled(other[:seeds], args.key))} | "
            f"{_rate(_pooled(shown, args.key))} | {_diff(paired_diff(ours, other, args.key))} |"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
