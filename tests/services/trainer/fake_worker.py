"""A stand-in for ``telldrive train``: writes log.jsonl records like the real trainer.

``--seed=1``: fails (exit 3) after a line on stderr; ``--seed=2``: slow, until SIGTERM;
otherwise: 10 steps per iteration, a few ms each, then exit 0.
"""

from __future__ import annotations

import json
import os
import signal
import sys
import time
from pathlib import Path

args = dict(a[2:].split("=", 1) for a in sys.argv[1:] if a.startswith("--") and "=" in a)
out = Path(args["out"])
out.mkdir(parents=True, exist_ok=True)
(out / "argv.json").write_text(json.dumps(sys.argv[1:]))
(out / "reflect_token").write_text(os.environ.get("TELLDRIVE_REFLECT_TOKEN", ""))
(out / "llm_key").write_text(os.environ.get("TELLDRIVE_LLM_API_KEY", ""))
# the service starts a run from its config.json (telldrive train --config)
config = json.loads(Path(args["config"]).read_text()) if "config" in args else args
steps, seed = int(config["steps"]), int(config["seed"])
stopping = False


def _stop(_sig: int, _frame: object) -> None:
    global stopping
    stopping = True


signal.signal(signal.SIGTERM, _stop)
if seed == 1:
    print("error: something broke", file=sys.stderr)
    sys.exit(3)
step = iteration = 0
give_up = time.monotonic() + 60  # never outlive a failed test by long
with (out / "log.jsonl").open("a") as log:
    while step < steps and not stopping and time.monotonic() < give_up:
        time.sleep(0.2 if seed == 2 else 0.01)
        step = min(steps, step + 10)
        iteration += 1
        log.write(json.dumps({"type": "train", "step": step, "iteration": iteration}) + "\n")
        log.write(
            json.dumps({"type": "eval", "step": step, "success_rate": 0.5, "mean_return": 1.5})
            + "\n"
        )
        log.flush()
(out / "checkpoints").mkdir(exist_ok=True)
print(f"done at {step}")
