"""Does a reduced grid rank the methods as the full grid does? Issue 19's check of `make
bench-paper-quick` (experiments/paper-quick.yaml) against the paper's grid
(experiments/paper.yaml, bench/results/paper-grid/).

    python bench/paper_rank.py --quick results/paper-quick [--full bench/results/paper-grid]

Both folders hold an experiment's ``cells/<scenario>/<method>/seed<k>/result.json``; both must
have tested on the same episodes (``final.seed``). For each scenario and each pair of methods
finished in both, the full grid's paired difference of success says which of the two is
better where its 95% interval excludes 0: the same test episodes, pooled over the seeds both
methods finished (the teacher alone, one cell, against each seed), as the experiment's report
writes it. The pair counts when it does: the reduced grid ranks it the same way if its own
paired difference has the same sign. Pairs that the full grid cannot tell apart are listed,
not counted: no grid can be asked to rank noise. The interval is the report's normal
approximation over all paired episodes (the seeds' episodes taken as independent); with few
discordant episodes it separates pairs that an exact sign test would not, so a pair the full
grid separates by a hair deserves less weight than its count.

Prints Markdown: per scenario, each method's success in both grids (ranked by the full grid),
then every pair with both differences and the verdict, then one line per scenario and in all
("ranked the same way: k of n pairs"; a tie in the reduced grid is not the same way). Exit
status 0; 1 with ``--strict`` when a counted pair is not ranked the same way; 2 when an input
is missing.
"""

from __future__ import annotations

import argparse
import json
import sys
from itertools import combinations
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from telldrive.experiments.report import _diff, _pooled, _rate, paired_diff  # noqa: E402

FULL = ROOT / "bench" / "results" / "paper-grid"
SCENARIOS = ("intersection", "merge", "highway")


def cells(exp_dir: Path) -> dict[str, dict[str, list[dict[str, Any]]]]:
    """scenario -> method -> finished seeds' result.json (with per-episode test outcomes)."""
    out: dict[str, dict[str, list[dict[str, Any]]]] = {}
    for p in sorted((exp_dir / "cells").glob("*/*/seed*/result.json")):
        r = json.loads(p.read_text())
        if (r.get("final") or {}).get("outcomes") is None:
            continue
        out.setdefault(p.parts[-4], {}).setdefault(p.parts[-3], []).append(r)
    return out


def diff(
    a: list[dict[str, Any]], b: list[dict[str, Any]], key: str = "final"
) -> tuple[float, tuple[float, float], int] | None:
    """a - b paired on the same test episodes, seed s against seed s on the seeds both
    finished, as the experiment's report pairs them; the teacher alone (deterministic: one
    cell) is paired with each seed of the other."""
    if len(b) == 1 and b[0].get("method") == "teacher-only":
        return paired_diff(a, b, key, once=True)
    if len(a) == 1 and a[0].get("method") == "teacher-only":
        d = paired_diff(b, a, key, once=True)
        return None if d is None else (0.0 - d[0], (0.0 - d[1][1], 0.0 - d[1][0]), d[2])
    return paired_diff(a, b, key)


def verdict(full: tuple[float, tuple[float, float], int] | None, quick: Any) -> str:
    if full is None:
        return "missing in the full grid"
    _, (lo, hi), _ = full
    if lo <= 0 <= hi:
        return "tied in the full grid (not counted)"
    if quick is None:
        return "**missing in the reduced grid**"
    if quick[0] == 0:
        return "**tied in the reduced grid**"
    return "same" if (quick[0] > 0) == (lo > 0) else "**reversed**"


def _significant(d: tuple[float, tuple[float, float], int] | None) -> bool:
    return d is not None and not d[1][0] <= 0 <= d[1][1]


def _rel(p: Path) -> str:
    try:
        return str(p.resolve().relative_to(ROOT))
    except ValueError:
        return str(p)


def compare(quick: Path, full: Path, key: str = "final") -> tuple[str, int, int]:
    """The Markdown report, the number of counted pairs and of those ranked the same way."""
    q, f = cells(quick), cells(full)
    lines: list[str] = [
        f"Reduced grid: `{_rel(quick)}`; full grid: `{_rel(full)}`; test: `{key}` "
        "(paired differences in points, 95% interval).",
        "",
    ]
    total = agree = sig_same = sig_reversed = lacking = 0
    for sc in SCENARIOS:
        qs, fs = q.get(sc, {}), f.get(sc, {})
        both = [m for m in fs if m in qs]
        if not both:
            continue
        seeds = {int((r.get(key) or {}).get("seed", -1)) for m in both for r in fs[m] + qs[m]}
        seeds.discard(-1)
        if len(seeds) > 1:
            raise ValueError(
                f"{sc}: the grids tested on different episodes (seeds {sorted(seeds)})"
            )
        both.sort(key=lambda m: -(_pooled(fs[m], key) or {"success": 0})["success"])
        lines += [
            f"### {sc}",
            "",
            "| method | full grid: seeds, success | reduced grid: seeds, success |",
            "|---|---|---|",
        ]
        lines += [
            f"| {m} | {len(fs[m])}, {_rate(_pooled(fs[m], key))} | "
            f"{len(qs[m])}, {_rate(_pooled(qs[m], key))} |"
            for m in both
        ]
        lines += ["", "| pair (a - b) | full grid | reduced grid | ranking |", "|---|---|---|---|"]
        n = k = ks = rs = miss = 0
        for a, b in combinations(both, 2):
            df, dq = diff(fs[a], fs[b], key), diff(qs[a], qs[b], key)
            v = verdict(df, dq)
            if v == "**missing in the reduced grid**":
                miss += 1
            elif v == "same" or v.startswith("**"):
                n += 1
                k += v == "same"
                ks += v == "same" and _significant(dq)
                rs += v == "**reversed**" and _significant(dq)
            lines.append(f"| {a} - {b} | {_diff(df)} | {_diff(dq)} | {v} |")
        more = f"; {miss} more it separates have no reduced-grid result" if miss else ""
        lines += [
            "",
            f"{sc}: ranked the same way: {k} of {n} pairs the full grid separates ({ks} of "
            f"them significantly in the reduced grid too; {rs} significantly reversed){more}.",
            "",
        ]
        total, agree = total + n, agree + k
        sig_same, sig_reversed, lacking = sig_same + ks, sig_reversed + rs, lacking + miss
    more = f"; {lacking} more have no reduced-grid result" if lacking else ""
    lines.append(
        f"In all: ranked the same way: {agree} of {total} pairs ({sig_same} significantly in the "
        f"reduced grid too; {sig_reversed} significantly reversed){more}."
    )
    return "\n".join(lines) + "\n", total, agree


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", type=Path, required=True, help="the reduced grid's folder")
    ap.add_argument("--full", type=Path, default=FULL, help="the full grid's folder")
    ap.add_argument("--key", choices=["final", "heldout"], default="final")
    ap.add_argument(
        "--strict", action="store_true", help="exit 1 if a counted pair is not ranked the same way"
    )
    args = ap.parse_args()
    for name, p in (("--quick", args.quick), ("--full", args.full)):
        if not list(p.glob("cells/*/*/seed*/result.json")):
            print(f"{name} {p}: no finished cells (cells/*/*/seed*/result.json)", file=sys.stderr)
            return 2
    try:
        text, total, agree = compare(args.quick, args.full, args.key)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(text, end="")
    return 1 if args.strict and agree < total else 0


if __name__ == "__main__":
    raise SystemExit(main())
