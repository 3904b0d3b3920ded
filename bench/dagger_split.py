"""Does the student fit its teacher's labels, and does the fit carry to states it was not fitted
on? The labelled states of a ``bench/dagger.py`` run, split 80 / 20 at random (seed 0): the
student's agreement with the labels on the 80% it is fitted on and on the other 20%.

    python bench/dagger_split.py runs/dagger/predictive-intersection-s0 [--epochs 40,200]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch
from dagger import fit  # bench/ (the script's own folder)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="+", type=Path, help="bench/dagger.py runs (--dir/<run>)")
    ap.add_argument("--epochs", default="40,200")
    args = ap.parse_args()
    torch.set_num_threads(1)
    print("| run | labelled states | epochs | agreement, fitted 80% | agreement, other 20% |")
    print("|---|---|---|---|---|")
    for run in args.runs:
        with np.load(run / "labels.npz", allow_pickle=False) as z:
            obs, actions = z["obs"], z["actions"]
        perm = np.random.default_rng(0).permutation(len(actions))
        cut = int(0.8 * len(actions))
        train, other = perm[:cut], perm[cut:]
        for epochs in (int(e) for e in args.epochs.split(",")):
            policy = fit(obs[train], actions[train], 5, 0, epochs)
            with torch.no_grad():
                got = [
                    float(
                        (
                            policy(torch.as_tensor(obs[i])).logits.argmax(-1).numpy() == actions[i]
                        ).mean()
                    )
                    for i in (train, other)
                ]
            print(
                f"| {run.name} | {len(actions)} | {epochs} | {100 * got[0]:.1f}% | "
                f"{100 * got[1]:.1f}% |",
                flush=True,
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
