"""Rule-based expert teacher vs highway-env's IDM/MOBIL ego vs a random policy, per scenario.

    python bench/teachers.py --episodes 100 --seed 0

Writes bench/results/teachers.md. Episode k of every policy uses seed + k: same traffic.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from _report import header  # bench/ (the script's own folder)

from telldrive.cli.common import format_table
from telldrive.evaluation import evaluate
from telldrive.schemas import SCENARIOS

TARGETS = {"intersection": 0.75, "merge": 0.85, "highway": 0.85}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--scenarios", default=",".join(SCENARIOS))
    ap.add_argument("--policies", default="rule,idm,random")
    ap.add_argument("--simulation", default="fast", choices=["fast", "stock"])
    ap.add_argument("--out", default="bench/results/teachers.md")
    args = ap.parse_args()
    rows = []
    t0 = time.time()
    for scenario in args.scenarios.split(","):
        for policy in args.policies.split(","):
            t = time.time()
            s = evaluate(
                scenario, policy, args.episodes, args.seed, {"simulation": args.simulation}
            )
            rows.append(s.as_dict())
            print(
                f"{scenario}/{policy}: {s.success_rate:.0%} in {time.time() - t:.0f} s", flush=True
            )
    table = format_table(rows)
    print(table)
    verdict = []
    for scenario in args.scenarios.split(","):
        by = {r["policy"]: r for r in rows if r["scenario"] == scenario}
        if "rule" not in by:
            continue
        rule = by["rule"]["success_rate"]
        idm = by.get("idm", {}).get("success_rate")
        ok = rule >= TARGETS[scenario] and (idm is None or rule > idm or rule == 1.0)
        verdict.append(
            f"- {scenario}: rule {rule:.0%} (target >= {TARGETS[scenario]:.0%}"
            + (f", IDM {idm:.0%}" if idm is not None else "")
            + f"): {'met' if ok else 'NOT met'}"
        )
    HEADER = "\n".join(header())
    text = f"""# Teachers: rule-based expert vs IDM/MOBIL vs random

{HEADER}
Wall time: {time.time() - t0:.0f} s

Episode k of every policy runs with seed {args.seed} + k, so each policy meets the same traffic.
`idm` is highway-env's own IDM/MOBIL model driving the ego vehicle (config `ego_policy: idm`).
dTTCP: mean over steps of |TTCP_other - TTCP_ego| of the most critical conflict (smallest TTCP).
Decision ms: policy time per step (scene building excluded; the scene takes 2-4 ms).

```
{table}
```

Targets:
{chr(10).join(verdict)}
"""
    Path(args.out).write_text(text)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
