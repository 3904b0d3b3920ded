"""The grid's outputs: the comparison table (md, csv), learning curves, teacher vs student.

Mean ± sample standard deviation over seeds; learning curves show the mean and a 95%
confidence band for the mean (Student's t with n-1 degrees of freedom) over seeds.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from telldrive.experiments.config import Cell, ExperimentConfig, MethodName
from telldrive.plots import pyplot

LABELS: dict[str, str] = {
    "la-ppo": "LA-PPO (ours)",
    "a-ppo": "A-PPO",
    "v-ppo": "V-PPO",
    "dqn": "DQN",
    "a2c": "A2C",
    "recurrent-ppo": "RecurrentPPO",
    "teacher-only": "Teacher only",
}
#: (result key, table header, format) in the order of the paper's Table.
COLUMNS = (
    ("success_rate", "Success Rate (%)", "pct"),
    ("mean_return", "Eval Reward", "{:.2f}"),
    ("mean_speed", "Avg. Speed (m/s)", "{:.2f}"),
    ("mean_delta_ttcp", "ΔTTCP (s)", "{:.2f}"),
    ("decision_ms", "Time per decision (ms)", "{:.3f}"),
)
EXTRA = ("crash_rate", "timeout_rate")
_T95 = {
    1: 12.706, 2: 4.303, 3: 3.182, 4: 2.776, 5: 2.571, 6: 2.447, 7: 2.365, 8: 2.306,
    9: 2.262, 10: 2.228, 12: 2.179, 15: 2.131, 20: 2.086, 30: 2.042,
}  # fmt: skip


def t95(n: int) -> float:
    """Two-sided 95% Student t quantile for the mean of n samples (conservative between rows)."""
    df = n - 1
    if df < 1:
        return 0.0
    for k in sorted(_T95):
        if df <= k:
            return _T95[k]
    return 1.96


def label(method: str, cfg: ExperimentConfig) -> str:
    if method == "teacher-only":
        rounds = cfg.overrides.get("teacher-only", {}).get("loop_rounds", 0)
        loop = f", closed loop of {rounds} rounds" if rounds else ""
        return f"Teacher only ({cfg.teacher.label}{loop})"
    return LABELS[method]


def load_results(exp_dir: Path, plan: list[Cell]) -> dict[str, dict[str, Any]]:
    out: dict[str, dict[str, Any]] = {}
    for c in plan:
        path = cell_dir(exp_dir, c) / "result.json"
        if path.exists():
            out[c.key] = json.loads(path.read_text())
    return out


def cell_dir(exp_dir: Path, c: Cell) -> Path:
    return exp_dir / "cells" / c.scenario / c.method / f"seed{c.seed}"


def _stats(values: list[float | None]) -> tuple[float | None, float | None]:
    xs = [float(v) for v in values if v is not None and math.isfinite(float(v))]
    if not xs:
        return None, None
    std = float(np.std(xs, ddof=1)) if len(xs) > 1 else 0.0
    return float(np.mean(xs)), std


def rows(
    cfg: ExperimentConfig, plan: list[Cell], results: dict[str, dict[str, Any]]
) -> list[dict[str, Any]]:
    """One row per (scenario, method) in config order, with mean and std of every metric."""
    out = []
    for scenario in cfg.scenarios:
        for method in cfg.methods:
            planned = [c for c in plan if c.scenario == scenario and c.method == method]
            got = [results[c.key] for c in planned if c.key in results]
            row: dict[str, Any] = {
                "scenario": scenario,
                "method": method,
                "label": label(method, cfg),
                "seeds": len(got),
                "seeds_planned": len(planned),
                "steps": cfg.steps if method != "teacher-only" else 0,
                "episodes": cfg.eval.episodes,
            }
            for key in [k for k, _, _ in COLUMNS] + list(EXTRA):
                row[f"{key}_mean"], row[f"{key}_std"] = _stats([r["final"][key] for r in got])
            held = [r["heldout"] for r in got if "heldout" in r]
            row["heldout_seeds"] = len(held)
            row["heldout_success_rate_mean"], row["heldout_success_rate_std"] = _stats(
                [h["success_rate"] for h in held]
            )
            row["train_s_mean"], _ = _stats([r.get("train_s") for r in got])
            fallback = sum(
                r.get("teacher_stats", {}).get("sources", {}).get("fallback", 0) for r in got
            )
            asked = sum(sum(r.get("teacher_stats", {}).get("sources", {}).values()) for r in got)
            row["teacher_fallback_share"] = fallback / asked if asked else None
            out.append(row)
    return out


def _fmt(mean: float | None, std: float | None, fmt: str, n: int) -> str:
    if mean is None:
        return "-"
    if fmt == "pct":
        text = f"{100 * mean:.0f}"
        return text if n < 2 or std is None else f"{text} ± {100 * std:.0f}"
    text = fmt.format(mean)
    return text if n < 2 or std is None else f"{text} ± {fmt.format(std)}"


def _envs_text(cfg: ExperimentConfig) -> str:
    """How many envs the cells had: one count, or each trained method's."""
    trained = [m for m in cfg.methods if m != "teacher-only"]
    counts = {m: cfg.envs_for(m) for m in trained}
    if len(set(counts.values())) <= 1:
        n = next(iter(counts.values()), cfg.envs_for(cfg.methods[0]))
        return f"{n} env(s) per cell"
    return "envs per cell: " + ", ".join(f"{m} {n}" for m, n in counts.items())


def table_md(cfg: ExperimentConfig, table: list[dict[str, Any]]) -> str:
    from telldrive.evaluation import DECISION_TIMING

    head = ["Scenario", "Model", "Seeds", *(h for _, h, _ in COLUMNS), "Held-out Success (%)"]
    trained = any(m != "teacher-only" for m in cfg.methods)
    budget = (
        f"Budget: {cfg.steps} env steps per trained cell ({_envs_text(cfg)}); "
        if trained
        else "No trained cells: the teacher drives alone; "
    )
    rule_alone = "teacher-only" in cfg.methods and cfg.teacher.offline
    lines = [
        f"# {cfg.name}: comparison of methods",
        "",
        f"{budget}seeds {', '.join(map(str, cfg.seeds))}. Final evaluation: "
        f"{cfg.eval.episodes} episodes (seeds {cfg.eval.seed}+k, the same for every method), "
        "greedy policy. Cells: mean ± std over seeds. "
        + (
            f"The teacher acting alone with the {cfg.teacher.backend} backend is deterministic: "
            "one seed. "
            if rule_alone
            else ""
        )
        + "Held-out: the same test seeds on each scenario's held-out traffic (below). Time per "
        f"decision (the paper's Consumption Time, there in seconds): {DECISION_TIMING}.",
        "",
        "| " + " | ".join(head) + " |",
        "|" + "---|" * len(head),
    ]
    last = None
    for r in table:
        shown = r["scenario"] if r["scenario"] != last else ""
        last = r["scenario"]
        n = r["seeds"]
        seeds = str(n) if n == r["seeds_planned"] else f"{n} of {r['seeds_planned']}"
        cells = [
            _fmt(r[f"{k}_mean"], r[f"{k}_std"], f, n) if n else "unfinished" for k, _, f in COLUMNS
        ]
        h = r["heldout_seeds"]
        cells.append(
            _fmt(r["heldout_success_rate_mean"], r["heldout_success_rate_std"], "pct", h)
            if h
            else "-"
        )
        model = r["label"]
        if r["teacher_fallback_share"]:
            model += f" [{r['teacher_fallback_share']:.0%} rule fallbacks]"
        lines.append("| " + " | ".join([shown, model, seeds, *cells]) + " |")
    return "\n".join(lines) + "\n"


# -- pooled success with intervals, held-out traffic, paired differences ------------------------


def _pooled(got: list[dict[str, Any]], key: str) -> dict[str, Any] | None:
    """Success, crash and timeout pooled over the cells' episodes of ``key`` (final or
    heldout), with the success's 95% Wilson interval; None if a cell lacks per-episode
    outcomes."""
    from telldrive.teachers.loop import wilson

    tests = [r.get(key) or {} for r in got]
    if not tests or any("outcomes" not in t for t in tests):
        return None
    letters = "".join(t["outcomes"] for t in tests)
    n = len(letters)
    k = letters.count("s")
    return {
        "n": n,
        "success": k / n,
        "ci95": wilson(k, n),
        "crash": letters.count("c") / n,
        "timeout": letters.count("t") / n,
    }


def paired_diff(
    ours: list[dict[str, Any]], other: list[dict[str, Any]], key: str, once: bool = False
) -> tuple[float, tuple[float, float], int] | None:
    """Mean success difference (ours - other) over the same test episodes, with its 95%
    interval: our seed s's episode k against the other's seed s's, on the seeds both have
    finished (``once``: a method that runs one cell, the deterministic teacher, against each of
    ours); None without per-episode outcomes or a common seed."""
    if once and len(other) == 1:
        other = other * len(ours)
    elif all("seed" in r for r in [*ours, *other]):
        theirs = {r["seed"]: r for r in other}
        pairs = [(r, theirs[r["seed"]]) for r in ours if r["seed"] in theirs]
        ours, other = [x for x, _ in pairs], [y for _, y in pairs]
    a = [r.get(key, {}).get("outcomes") for r in ours]
    b = [r.get(key, {}).get("outcomes") for r in other]
    if not a or not b or None in a or None in b:
        return None
    if len(a) != len(b) or any(len(x) != len(y) for x, y in zip(a, b, strict=True)):
        return None
    from telldrive.teachers.loop import mean_ci95

    d = [
        float(p == "s") - float(q == "s")
        for x, y in zip(a, b, strict=True)
        for p, q in zip(x, y, strict=True)
    ]
    return (*mean_ci95(d), len(d))


def _rate(p: dict[str, Any] | None) -> str:
    if p is None:
        return "-"
    lo, hi = p["ci95"]
    return (
        f"{100 * p['success']:.1f}% [{100 * lo:.1f}, {100 * hi:.1f}] "
        f"({p['n']}), {100 * p['crash']:.0f}% / {100 * p['timeout']:.0f}%"
    )


def _diff(d: tuple[float, tuple[float, float], int] | None) -> str:
    if d is None:
        return "-"
    mean, (lo, hi), _ = d
    lo, hi = max(lo, -1.0), min(hi, 1.0)  # a difference of successes is within +-1
    verdict = "above" if lo > 0 else "below" if hi < 0 else "n.s."
    return f"{100 * mean:+.1f} [{100 * lo:+.1f}, {100 * hi:+.1f}] {verdict}"


def intervals_md(
    cfg: ExperimentConfig, plan: list[Cell], results: dict[str, dict[str, Any]]
) -> str:
    """Success pooled over seeds with 95% intervals, default and held-out traffic, and the
    paired differences of la-ppo (or the first of our methods) with every other method."""
    ours: MethodName | None = "la-ppo" if "la-ppo" in cfg.methods else None
    lines = [
        "",
        "## Success with 95% intervals, default and held-out traffic",
        "",
        f"Pooled over the finished seeds: success [95% Wilson interval] (episodes), then crash / "
        f"timeout. Held-out: the same seeds ({cfg.eval.seed}+k) on each scenario's held-out "
        "traffic (`telldrive.experiments.config.HELDOUT_TRAFFIC`: denser, 30% abnormal-speed "
        "drivers; never trained on). "
        + (
            "Paired: la-ppo minus the method on the same test episodes (seed s against seed s, on "
            "the seeds both have finished; the deterministic teacher's one cell against each "
            "seed), mean and 95% interval; "
            "'above' / 'below' when the interval excludes zero. The interval treats every "
            "episode pair as independent (normal approximation): it measures how much the "
            "difference could move on other test episodes, not on other training seeds."
            if ours
            else ""
        ),
        "",
    ]
    head = ["Scenario", "Model", "Success (default)", "Success (held-out)", "Held-out drop"]
    if ours:
        head += ["la-ppo minus it (default)", "la-ppo minus it (held-out)"]
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for scenario in cfg.scenarios:
        by: dict[str, list[dict[str, Any]]] = {
            m: [
                results[c.key]
                for c in plan
                if c.scenario == scenario and c.method == m and c.key in results
            ]
            for m in cfg.methods
        }
        shown: str = scenario
        for method in cfg.methods:
            got = by[method]
            if not got:
                continue
            base, held = _pooled(got, "final"), _pooled(got, "heldout")
            drop = (
                f"{100 * (base['success'] - held['success']):+.1f} points"
                if base is not None and held is not None
                else "-"
            )
            row = [shown, label(method, cfg), _rate(base), _rate(held), drop]
            if ours:
                if method == ours or not by[ours]:
                    row += ["", ""]
                else:
                    once = sum(c.scenario == scenario and c.method == method for c in plan) == 1
                    row += [
                        _diff(paired_diff(by[ours], got, "final", once)),
                        _diff(paired_diff(by[ours], got, "heldout", once)),
                    ]
            lines.append("| " + " | ".join(row) + " |")
            shown = ""
    return "\n".join(lines) + "\n"


def steps_to(curves: list[list[dict[str, Any]]], level: float) -> int | None:
    """The first learning-curve step at which the mean success over the seeds' curves (as
    :func:`band` draws it) is at least ``level``; None if it never is."""
    return _first_at(band(curves, "success_rate"), level)


def _first_at(b: tuple[np.ndarray, ...] | None, level: float) -> int | None:
    if b is None:
        return None
    grid, mean, _ = b
    hit = np.flatnonzero(mean >= level - 1e-9)
    return int(grid[hit[0]]) if hit.size else None


def _steps(n: int | None, budget: int) -> str:
    return f"{n:,}" if n is not None else f"not in {budget:,}"


def speed_md(cfg: ExperimentConfig, plan: list[Cell], results: dict[str, dict[str, Any]]) -> str:
    """Steps to 70% and 90% success of every trained method, and la-ppo's against v-ppo's (the
    paper's claim: the teacher's guidance halves the steps; where v-ppo is at 70% at its
    first point, the comparison is at 90%)."""
    trained = [m for m in cfg.methods if m != "teacher-only"]
    lines = [
        "",
        "## Steps to 70% and 90% success",
        "",
        "The first learning-curve point at which the mean success over the finished seeds "
        f"reaches the level ({cfg.eval.curve_episodes} episodes per seed and point, on "
        f"seeds {cfg.eval.curve_start}+k; the curve figures' mean). 'not in N': not within "
        "the budget.",
        "",
        "| Scenario | Model | Seeds | Steps to 70% | Steps to 90% |",
        "|---|---|---|---|---|",
    ]
    verdicts = []
    for scenario in cfg.scenarios:
        shown: str = scenario
        found: dict[str, tuple[int | None, int | None, int | None]] = {}  # 70%, 90%, first
        for method in trained:
            curves = [
                results[c.key].get("curve") or []
                for c in plan
                if c.scenario == scenario and c.method == method and c.key in results
            ]
            curves = [c for c in curves if c]
            if not curves:
                continue
            b = band(curves, "success_rate")
            at70, at90 = _first_at(b, 0.7), _first_at(b, 0.9)
            first = int(b[0][0]) if b is not None else None
            found[method] = (at70, at90, first)
            lines.append(
                f"| {shown} | {label(method, cfg)} | {len(curves)} | "
                f"{_steps(at70, cfg.steps)} | {_steps(at90, cfg.steps)} |"
            )
            shown = ""
        if "la-ppo" in found and "v-ppo" in found:
            la, vp = found["la-ppo"], found["v-ppo"]
            level, i = (90, 1) if vp[0] is not None and vp[0] == vp[2] else (70, 0)
            ours, theirs = la[i], vp[i]
            if ours is None:
                verdict = f"not met: la-ppo does not reach {level}% in {cfg.steps:,} steps"
            elif theirs is None:
                verdict = f"met: v-ppo does not reach {level}% in {cfg.steps:,} steps"
            else:
                ratio = ours / theirs
                verdict = (
                    f"{'met' if ratio <= 0.5 else 'not met'}: la-ppo {ours:,} against "
                    f"v-ppo {theirs:,} steps, {ratio:.2f}x"
                )
            verdicts.append(f"- {scenario}, steps to {level}% (target: at most half): {verdict}")
    if verdicts:
        lines += ["", *verdicts]
    return "\n".join(lines) + "\n"


def table_csv(path: Path, table: list[dict[str, Any]]) -> None:
    keys = list(table[0]) if table else []
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        for r in table:
            w.writerow({k: ("" if v is None else v) for k, v in r.items()})


# -- figures ------------------------------------------------------------------------------------


def band(curves: list[list[dict[str, Any]]], key: str) -> tuple[np.ndarray, ...] | None:
    """Mean and 95% CI half-width of a metric over seeds, on the steps all seeds cover."""
    usable = [
        [(p["step"], p[key]) for p in c if p.get(key) is not None] for c in curves if len(c) > 0
    ]
    usable = [c for c in usable if c]
    if not usable:
        return None
    lo = max(c[0][0] for c in usable)
    hi = min(c[-1][0] for c in usable)
    grid = np.array(sorted({s for c in usable for s, _ in c if lo <= s <= hi}), float)
    if grid.size == 0:
        return None
    m = np.stack([np.interp(grid, [s for s, _ in c], [v for _, v in c]) for c in usable])
    mean = m.mean(0)
    n = len(usable)
    half = t95(n) * m.std(0, ddof=1) / math.sqrt(n) if n > 1 else np.zeros_like(mean)
    return grid, mean, half


def curves_png(
    cfg: ExperimentConfig,
    scenario: str,
    plan: list[Cell],
    results: dict[str, dict[str, Any]],
    path: Path,
) -> None:
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.2))
    panels = (("mean_return", "eval reward"), ("success_rate", "success rate"))
    for method in cfg.methods:
        got = [
            results[c.key]
            for c in plan
            if c.scenario == scenario and c.method == method and c.key in results
        ]
        if not got:
            continue
        for ax, (key, name) in zip(axes, panels, strict=True):
            if method == "teacher-only":
                mean, _ = _stats([r["final"][key] for r in got])
                if mean is not None:
                    ax.axhline(mean, ls="--", color="k", lw=1, label=label(method, cfg))
                continue
            b = band([r["curve"] for r in got], key)
            if b is None:
                continue
            grid, m, half = b
            (line,) = ax.plot(
                grid, m, marker="o", ms=2.5, label=f"{label(method, cfg)} (n={len(got)})"
            )
            ax.fill_between(grid, m - half, m + half, alpha=0.2, color=line.get_color())
            ax.set_xlabel("env steps")
            ax.set_ylabel(name)
    axes[1].set_ylim(-0.05, 1.05)
    if axes[0].get_legend_handles_labels()[0]:
        axes[0].legend(fontsize=8, loc="best")
    else:
        axes[0].text(0.5, 0.5, "no finished cells yet", ha="center", transform=axes[0].transAxes)
    fig.suptitle(
        f"{scenario}: mean and 95% CI over seeds ({cfg.eval.curve_episodes} episodes, seeds "
        f"{cfg.eval.curve_start}+k)"
    )
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def teacher_student_png(
    cfg: ExperimentConfig, table: list[dict[str, Any]], path: Path
) -> list[MethodName]:
    """Test success of the teacher acting alone vs the student(s); returns the students shown."""
    students: list[MethodName] = ["la-ppo"] if "la-ppo" in cfg.methods else []
    if not students:
        students = [m for m in cfg.methods if m != "teacher-only"]
    shown: list[MethodName] = ["teacher-only", *students]
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(max(5.0, 1.6 + 2.2 * len(cfg.scenarios)), 4))
    width = 0.8 / len(shown)
    x = np.arange(len(cfg.scenarios))
    for i, method in enumerate(shown):
        by = {r["scenario"]: r for r in table if r["method"] == method}
        means = [100 * (by[s]["success_rate_mean"] or 0.0) for s in cfg.scenarios]
        errs = [100 * (by[s]["success_rate_std"] or 0.0) for s in cfg.scenarios]
        bars = ax.bar(x + (i - (len(shown) - 1) / 2) * width, means, width, yerr=errs, capsize=3)
        bars.set_label(label(method, cfg))
        for rect, v in zip(bars, means, strict=True):
            ax.annotate(f"{v:.0f}", (rect.get_x() + rect.get_width() / 2, v), ha="center",
                        va="bottom", fontsize=8)  # fmt: skip
    ax.set_xticks(x, cfg.scenarios)
    ax.set_ylabel("test success rate (%)")
    ax.set_ylim(0, 110)
    ax.legend(fontsize=8)
    ax.set_title(f"Teacher vs student: {cfg.eval.episodes} test episodes", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return students


def wall_md(cfg: ExperimentConfig, plan: list[Cell], results: dict[str, dict[str, Any]]) -> str:
    """Each finished cell's wall time, per scenario and method, and the grid's in all."""
    sim = cfg.env_config.get("simulation", "batched")
    lines = [
        "",
        "## Wall time",
        "",
        "Each finished cell's wall time over all its starts (`wall_s_total`; a cell resumed "
        "before that field existed counts its last start only, marked *), as the cells ran: "
        "sharing the machine with the other cells and jobs of the time, pauses included. "
        f"Simulation: `{sim}` for every method's training envs (the SB3 baselines on one env "
        "each, `telldrive.experiments.sb3_envs`), unless an env config sets `simulation`.",
        "",
        "| Scenario | Model | Cells | Wall s per cell: mean (min-max) | Wall s in all |",
        "|---|---|---|---|---|",
    ]
    total, n = 0.0, 0
    for scenario in cfg.scenarios:
        shown: str = scenario
        for method in cfg.methods:
            got = [
                results[c.key]
                for c in plan
                if c.scenario == scenario and c.method == method and c.key in results
            ]
            walls, partial = [], False
            for r in got:
                w = r.get("wall_s_total", r.get("wall_s"))
                if w is None:
                    continue
                partial |= "wall_s_total" not in r and bool(r.get("resumed_from"))
                walls.append(float(w))
            if not walls:
                continue
            mark = "*" if partial else ""
            lines.append(
                f"| {shown} | {label(method, cfg)} | {len(walls)} | "
                f"{np.mean(walls):,.0f} ({min(walls):,.0f}-{max(walls):,.0f}){mark} | "
                f"{sum(walls):,.0f}{mark} |"
            )
            shown = ""
            total, n = total + sum(walls), n + len(walls)
    lines += [
        "",
        f"In all: {total:,.0f} s over {n} finished cells ({total / 3600:.1f} h of cell time).",
    ]
    return "\n".join(lines) + "\n"


def write_report(cfg: ExperimentConfig, exp_dir: Path, plan: list[Cell]) -> dict[str, Path]:
    """table.md, table.csv, curves-<scenario>.png, teacher-vs-student.png from finished cells."""
    results = load_results(exp_dir, plan)
    table = rows(cfg, plan, results)
    written: dict[str, Path] = {}
    md = table_md(cfg, table)
    md += intervals_md(cfg, plan, results)
    trained = [m for m in cfg.methods if m != "teacher-only"]
    if trained:
        md += speed_md(cfg, plan, results)
    if results:
        md += wall_md(cfg, plan, results)
    if trained:
        for scenario in cfg.scenarios:
            p = exp_dir / f"curves-{scenario}.png"
            curves_png(cfg, scenario, plan, results, p)
            written[f"curves-{scenario}"] = p
    if "teacher-only" in cfg.methods and trained:
        p = exp_dir / "teacher-vs-student.png"
        students = teacher_student_png(cfg, table, p)
        written["teacher-vs-student"] = p
        md += f"\nTeacher vs student ({', '.join(students)}): `teacher-vs-student.png`.\n"
    if trained:
        md += "Learning curves: " + ", ".join(f"`curves-{s}.png`" for s in cfg.scenarios) + "\n"
    missing = [c.key for c in plan if c.key not in results]
    if missing:
        md += f"\nNot finished ({len(missing)}): " + ", ".join(missing) + "\n"
    commits = {str(r.get("versions", {}).get("git_commit")) for r in results.values()}
    if len(commits) > 1:
        md += f"\nCells come from different commits: {', '.join(sorted(commits))}\n"
    (exp_dir / "table.md").write_text(md)
    table_csv(exp_dir / "table.csv", table)
    written["table.md"] = exp_dir / "table.md"
    written["table.csv"] = exp_dir / "table.csv"
    return written
