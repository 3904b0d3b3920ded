"""The LLM teacher alone, against a real OpenAI-compatible endpoint (make llm-local).

    python bench/llm_teacher.py --base-url http://127.0.0.1:8080/v1 --model local \
        --episodes 5 [--scenarios intersection,merge,highway] [--prompt small] [--max-tokens 24]

Per scenario: the in-process LLM teacher (telldrive.teachers.llm) drives ``--episodes`` episodes
on seeds 30000+k, and the rule teacher drives the same seeds; reported are success, crash and
timeout with 95% Wilson intervals, the parse stages (json, delimiter, name, repair) and
fallbacks by cause, the latency per advice (the engine's, prompt and repair included) and the
wall time. Resumable: each finished scenario is kept in ``--root`` and reused.
Writes bench/results/llm-teacher.md.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import httpx
from _report import header  # bench/ (the script's own folder)

from telldrive.driving import action_index
from telldrive.evaluation import evaluate, run_episodes, summarize
from telldrive.teachers.llm import LLMTeacher, llm_config
from telldrive.teachers.loop import wilson

SEED = 30_000


def rate(k: int, n: int) -> str:
    low, high = wilson(k, n)
    return f"{k / n:.0%} [{low:.0%}, {high:.0%}]"


def run_scenario(scenario: str, args: argparse.Namespace) -> dict[str, Any]:
    teacher = LLMTeacher(
        llm_config(
            args.base_url,
            args.model,
            max_tokens=args.max_tokens,
            timeout_s=args.timeout,
            prompt_version=args.prompt,
        )
    )
    teacher.check()
    latencies: list[float] = []
    sources: dict[str, int] = {}
    actions: dict[str, int] = {}

    def choose(env: Any, scene: Any, obs: Any) -> int:
        advice = teacher.advise_one(scene)
        latencies.append(advice.latency_ms)
        sources[advice.source] = sources.get(advice.source, 0) + 1
        actions[advice.action] = actions.get(advice.action, 0) + 1
        return action_index(env, advice.action)

    t0 = time.time()
    try:
        results = list(run_episodes(scenario, choose, args.episodes, SEED))
    finally:
        teacher.close()
    wall = time.time() - t0
    llm = summarize(scenario, "llm", SEED, results)
    rule = evaluate(scenario, "rule", args.episodes, SEED)
    return {
        "scenario": scenario,
        "episodes": args.episodes,
        "llm": llm.as_dict(),
        "rule": rule.as_dict(),
        "counts": teacher.metrics.summary(),
        "sources": sources,
        "actions": actions,
        "latency_ms": {
            "n": len(latencies),
            "mean": statistics.fmean(latencies),
            "p50": statistics.median(latencies),
            "max": max(latencies),
        },
        "wall_s": wall,
        "load": os.getloadavg()[0],
    }


def report(rows: list[dict[str, Any]], args: argparse.Namespace, server: str) -> str:
    lines = [
        "# The LLM teacher alone, on a real local model",
        "",
        *header(),
        f"Endpoint: {args.base_url}, model `{args.model}` ({server}); "
        f"prompt {args.prompt}, max_tokens {args.max_tokens}, temperature 0, "
        f"timeout {args.timeout:g} s per attempt",
        f"Seeds {SEED}+k for both teachers (the same traffic); the rule teacher alongside.",
        "",
        "| scenario | episodes | LLM teacher success | crash | timeout | rule teacher success "
        "| advice by source | parse stages | fallbacks by cause | latency per advice (ms: "
        "mean / p50 / max) | wall | 1-min load |",
        "|---|---:|---|---:|---:|---|---|---|---|---|---:|---:|",
    ]
    for r in rows:
        n, llm, rule = r["episodes"], r["llm"], r["rule"]
        c = r["counts"]
        stages = ", ".join(f"{k[6:]} {v}" for k, v in c.items() if k.startswith("stage:")) or "-"
        falls = ", ".join(f"{k[9:]} {v}" for k, v in c.items() if k.startswith("fallback:")) or "-"
        src = ", ".join(f"{k} {v}" for k, v in sorted(r["sources"].items()))
        lat = r["latency_ms"]
        lines.append(
            f"| {r['scenario']} | {n} | {rate(round(llm['success_rate'] * n), n)} "
            f"| {llm['crash_rate']:.0%} | {llm['timeout_rate']:.0%} "
            f"| {rate(round(rule['success_rate'] * n), n)} | {src} | {stages} | {falls} "
            f"| {lat['mean']:.0f} / {lat['p50']:.0f} / {lat['max']:.0f} | {r['wall_s']:.0f} s "
            f"| {r['load']:.1f} |"
        )
    return "\n".join(lines) + "\n"


def add_llm_args(ap: argparse.ArgumentParser) -> None:
    """The endpoint and the engine settings that suit a small local model (docs/llm.md)."""
    ap.add_argument("--base-url", default="http://127.0.0.1:8080/v1")
    ap.add_argument("--model", default="local")
    ap.add_argument("--prompt", default="small", help="prompt version: small or v1")
    ap.add_argument("--max-tokens", type=int, default=24)
    ap.add_argument("--timeout", type=float, default=120.0, help="per attempt [s]")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    add_llm_args(ap)
    ap.add_argument("--episodes", type=int, default=5)
    ap.add_argument("--scenarios", default="intersection,merge,highway")
    ap.add_argument("--root", default="runs/llm-teacher")
    ap.add_argument("--out", default="bench/results/llm-teacher.md")
    args = ap.parse_args()
    root = Path(args.root)
    root.mkdir(parents=True, exist_ok=True)
    try:
        models = httpx.get(f"{args.base_url}/models", timeout=5).json()
        server = ", ".join(m.get("id", "?") for m in models.get("data", []))
    except (httpx.HTTPError, ValueError) as exc:
        print(f"error: {args.base_url} does not answer: {exc}", file=sys.stderr)
        return 2
    rows = []
    for scenario in args.scenarios.split(","):
        cached = root / f"{scenario}-{args.episodes}-{args.prompt}-{args.max_tokens}.json"
        if cached.exists():
            rows.append(json.loads(cached.read_text()))
            continue
        row = run_scenario(scenario, args)
        cached.write_text(json.dumps(row, indent=2))
        rows.append(row)
        print(json.dumps({k: row[k] for k in ("scenario", "counts", "latency_ms", "wall_s")}))
    Path(args.out).write_text(report(rows, args, f"served as {server}"))
    print(Path(args.out).read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
