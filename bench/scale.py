"""Training throughput against the number of rollout workers: the local backend and Ray actors.

    python bench/scale.py --scenario intersection --workers 1,2 --rollout-steps 400 \\
        --iterations 3 [--ray-address ADDR]

For each W in --workers, the same run (same seed and config, W envs) on the local backend (one
env in the trainer's process, W - 1 in env worker processes) and on the ray backend (W actors of
one env each, on a local Ray instance with W CPUs, or the cluster at --ray-address). The first
iteration is the warm-up (env workers or actors starting); steps/s is over the others:

- train steps/s: env steps per second of whole iterations (rollout + PPO update);
- rollout steps/s: env steps per second of the rollouts alone;
- same numbers: whether the ray run's train records equal the local run's (they should).

Per-iteration overhead of the ray backend (medians over the timed iterations): ``put`` is
putting the weights in the object store (once per iteration), ``broadcast + gather`` is the
rollout's wall time less the slowest worker's own rollout time (dispatch, the workers fetching
and loading the weights, their shards coming back and merging). A broadcast probe after the runs
times ``put`` plus every worker loading the weights (a round trip, no rollout).

Writes --output (bench/results/scale.md).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from _report import header  # bench/ (the script's own folder)

TIMING = {"sps", "learn_share", "decision_ms", "workers_replaced", "ray_overhead_s"}


def run(cfg: Any, backend: str, workers: int, address: str | None) -> dict[str, Any]:
    from telldrive.rl.trainer import Trainer

    iterations: list[dict[str, float]] = []
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        trainer = Trainer(
            cfg, Path(d), progress=False, backend=backend, num_workers=workers, ray_address=address
        )
        trainer._maybe_evaluate = lambda: None  # type: ignore[method-assign]
        iteration = trainer._iteration

        def timed(rollouts: Any) -> Any:
            st = trainer.state
            step0, learn0, s0 = st.global_step, st.learn_s, time.perf_counter()
            record = iteration(rollouts)
            row = {
                "steps": st.global_step - step0,
                "s": time.perf_counter() - s0,
                "learn_s": st.learn_s - learn0,
            }
            timings = getattr(rollouts, "timings", None)
            if timings is not None:
                row.update(
                    put_s=timings.put_s,
                    gather_s=max(timings.wall_s - timings.worker_s, 0.0),
                    worker_s=timings.worker_s,
                )
            iterations.append(row)
            return record

        trainer._iteration = timed  # type: ignore[method-assign]
        trainer.train()
        wall = time.perf_counter() - t0
        lines = (Path(d) / "log.jsonl").read_text().splitlines()
        records = [
            {k: v for k, v in r.items() if k not in TIMING}
            for r in map(json.loads, lines)
            if r["type"] == "train"
        ]
    timed_its = iterations[1:] or iterations
    steps = sum(i["steps"] for i in timed_its)
    secs = sum(i["s"] for i in timed_its)
    rollout_secs = sum(i["s"] - i["learn_s"] for i in timed_its)
    out: dict[str, Any] = {
        "backend": backend,
        "workers": workers,
        "train_sps": steps / secs,
        "rollout_sps": steps / rollout_secs,
        "warmup_s": iterations[0]["s"],
        "wall_s": wall,
        "records": records,
    }
    if backend == "ray":
        for key in ("put_s", "gather_s", "worker_s"):
            out[key] = statistics.median(i[key] for i in timed_its)
    return out


def broadcast_probe(cfg: Any, workers: int, rounds: int) -> dict[str, float]:
    """Median seconds of put + every worker loading the weights; the weights' size."""
    import ray

    from telldrive.rl.ray_backend import RayRollouts
    from telldrive.rl.trainer import Trainer

    trainer = Trainer(cfg, Path(tempfile.gettempdir()), progress=False)  # writes nothing
    policy = trainer.policy
    rollouts = RayRollouts(cfg, workers, trainer._perm)
    try:
        ray.get([a.info.remote() for a in rollouts.actors])  # started
        times = []
        for _ in range(rounds):
            t0 = time.perf_counter()
            ref = rollouts.put_weights(policy)
            ray.get([a.load.remote(ref) for a in rollouts.actors])
            times.append(time.perf_counter() - t0)
    finally:
        rollouts.close()
    size = sum(v.numel() * v.element_size() for v in policy.state_dict().values())
    return {"broadcast_s": statistics.median(times), "bytes": float(size)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenario", default="intersection")
    ap.add_argument("--algo", default="v-ppo")
    ap.add_argument("--workers", default="1,2")
    ap.add_argument("--rollout-steps", type=int, default=400)
    ap.add_argument("--iterations", type=int, default=3)
    ap.add_argument("--epochs", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--ray-address", default=None)
    ap.add_argument("--probe-rounds", type=int, default=20)
    ap.add_argument("--output", default="bench/results/scale.md")
    args = ap.parse_args()

    import ray

    from telldrive.rl import TrainConfig

    counts = [int(w) for w in args.workers.split(",")]
    load0 = os.getloadavg()
    if args.ray_address:
        ray.init(address=args.ray_address, logging_level="WARNING", log_to_driver=False)
    else:
        ray.init(
            address="local",  # a fresh instance with W CPUs
            num_cpus=max(counts),
            include_dashboard=False,
            logging_level="WARNING",
            log_to_driver=False,
        )
    rows: list[dict[str, Any]] = []
    probes: dict[int, dict[str, float]] = {}
    try:
        for w in counts:
            cfg = TrainConfig(
                scenario=args.scenario,
                algo=args.algo,
                steps=args.iterations * args.rollout_steps,
                num_envs=w,
                rollout_steps=args.rollout_steps,
                epochs=args.epochs,
                seed=args.seed,
                eval_every=10**9,
                eval_episodes=1,
            )
            local = run(cfg, "local", w, None)
            remote = run(cfg, "ray", w, args.ray_address)
            remote["same"] = remote["records"] == local["records"]
            rows += [local, remote]
            probes[w] = broadcast_probe(cfg, w, args.probe_rounds)
            print(
                f"W={w}: local {local['train_sps']:.1f} sps, ray {remote['train_sps']:.1f} sps, "
                f"same={remote['same']}",
                file=sys.stderr,
            )
    finally:
        ray.shutdown()
    load1 = os.getloadavg()
    write(args, rows, probes, load0, load1)


def write(
    args: argparse.Namespace,
    rows: list[dict[str, Any]],
    probes: dict[int, dict[str, float]],
    load0: tuple[float, float, float],
    load1: tuple[float, float, float],
) -> None:
    import ray

    lines = [
        "# Rollout workers: local backend vs Ray actors",
        "",
        *header(),
        f"Load average {load0[0]:.1f} before, {load1[0]:.1f} after (shared); torch 1 thread; "
        f"Ray {ray.__version__}, "
        + (f"cluster {args.ray_address}" if args.ray_address else "local instance"),
        "",
        f"Scenario {args.scenario}, {args.algo}, W envs (one per worker), rollout "
        f"{args.rollout_steps} steps, {args.epochs} epochs, {args.iterations} iterations; "
        "the first is the warm-up and steps/s is over the others. No evaluation.",
        "",
        "| backend | workers | train steps/s | rollout steps/s | warm-up s "
        "| same numbers as local |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        same = "-" if r["backend"] == "local" else ("yes" if r["same"] else "NO")
        lines.append(
            f"| {r['backend']} | {r['workers']} | {r['train_sps']:.1f} | {r['rollout_sps']:.1f} "
            f"| {r['warmup_s']:.1f} | {same} |"
        )
    lines += [
        "",
        "Ray backend, per iteration (ms, medians): put = weights into the object store once; "
        "broadcast + gather = rollout wall time less the slowest worker's own rollout; probe = "
        "put + every worker loading the weights, no rollout.",
        "",
        "| workers | weights KiB | put ms | broadcast + gather ms | slowest worker's rollout ms "
        "| probe ms |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        if r["backend"] != "ray":
            continue
        p = probes[r["workers"]]
        lines.append(
            f"| {r['workers']} | {p['bytes'] / 1024:.0f} | {1e3 * r['put_s']:.1f} "
            f"| {1e3 * r['gather_s']:.1f} | {1e3 * r['worker_s']:.0f} "
            f"| {1e3 * p['broadcast_s']:.1f} |"
        )
    Path(args.output).parent.mkdir(parents=True, exist_ok=True)
    Path(args.output).write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
