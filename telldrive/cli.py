"""The ``telldrive`` command."""

from __future__ import annotations

import importlib
import importlib.util
import json
import sys
from typing import Any, NoReturn

import typer

from telldrive.schemas import SCENARIOS

app = typer.Typer(
    name="telldrive",
    help=(
        "TeLL-Drive: an LLM teacher (or the offline rule-based expert) guides a PPO student "
        "to drive in highway-env; the student then drives alone, in milliseconds.\n\n"
        "Scenarios: intersection (unprotected left turn), merge (high-speed ramp merge), "
        "highway (four-lane adaptive cruise)."
    ),
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

SERVICES = ("memory", "teacher", "student", "trainer", "dashboard")


def fail(message: str, code: int = 2) -> NoReturn:
    """One line on stderr, a non-zero exit, never a traceback."""
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(code)


def _scenarios(value: str) -> list[str]:
    if value == "all":
        return list(SCENARIOS)
    names = [v.strip() for v in value.split(",") if v.strip()]
    for n in names:
        if n not in SCENARIOS:
            fail(f"--scenario: unknown scenario {n!r}; expected one of {', '.join(SCENARIOS)}, all")
    return names


def _env_config(path: str | None) -> dict[str, Any]:
    from telldrive.driving import ConfigError, load_config_file

    if path is None:
        return {}
    try:
        return load_config_file(path)
    except ConfigError as exc:
        fail(f"--env-config: {exc}")


def format_table(rows: list[dict[str, Any]]) -> str:
    cols = [
        ("scenario", "Scenario", "{}"),
        ("policy", "Policy", "{}"),
        ("episodes", "Episodes", "{}"),
        ("success_rate", "Success", "{:.0%}"),
        ("crash_rate", "Crash", "{:.0%}"),
        ("timeout_rate", "Timeout", "{:.0%}"),
        ("mean_return", "Return", "{:.2f}"),
        ("mean_speed", "Speed m/s", "{:.2f}"),
        ("mean_delta_ttcp", "dTTCP s", "{:.2f}"),
        ("decision_ms", "Decision ms", "{:.3f}"),
    ]
    cells = [[h for _, h, _ in cols]]
    for r in rows:
        cells.append(["-" if r[k] is None else f.format(r[k]) for k, _, f in cols])
    widths = [max(len(row[i]) for row in cells) for i in range(len(cols))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(row, widths, strict=True)) for row in cells]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


@app.command("eval")
def eval_cmd(
    policy: str = typer.Option("rule", help="rule (expert teacher), random, or idm (highway-env)"),
    scenario: str = typer.Option("intersection", help="intersection, merge, highway, or all"),
    episodes: int = typer.Option(20, help="episodes per scenario"),
    seed: int = typer.Option(0, help="episode k uses seed + k"),
    env_config: str | None = typer.Option(None, "--env-config", help="JSON file of env overrides"),
    as_json: bool = typer.Option(False, "--json", help="print JSON instead of a table"),
    progress: bool = typer.Option(True, help="show a progress bar on stderr"),
) -> None:
    """Evaluate a policy: success rate, return, speed, delta TTCP and decision time per step."""
    from tqdm import tqdm

    from telldrive.driving import ConfigError, check_config
    from telldrive.evaluation import POLICIES, evaluate

    if policy not in POLICIES:
        fail(f"--policy: unknown policy {policy!r}; expected one of {', '.join(POLICIES)}")
    if episodes < 1:
        fail(f"--episodes must be >= 1, got {episodes}")
    names = _scenarios(scenario)
    overrides = _env_config(env_config)
    for name in names:
        try:
            check_config(name, overrides)
        except ConfigError as exc:
            fail(f"--env-config: {exc}")
    rows = []
    for name in names:
        bar = tqdm(
            total=episodes,
            desc=f"{name}/{policy}",
            unit="ep",
            disable=not progress,
            file=sys.stderr,
        )
        wins = 0

        def tick(result: Any, bar: Any = bar) -> None:
            nonlocal wins
            wins += int(result.success)
            bar.update(1)
            bar.set_postfix(success=f"{wins / bar.n:.0%}")

        summary = evaluate(name, policy, episodes, seed, overrides, progress=tick)
        bar.close()
        rows.append(summary.as_dict())
    typer.echo(json.dumps(rows, indent=2) if as_json else format_table(rows))


@app.command("scene")
def scene_cmd(
    scenario: str = typer.Option("intersection", help="intersection, merge or highway"),
    seed: int = typer.Option(0),
    steps: int = typer.Option(0, help="rule-teacher steps to drive before the snapshot"),
    as_json: bool = typer.Option(False, "--json", help="the Scene as JSON instead of text"),
    env_config: str | None = typer.Option(None, "--env-config"),
) -> None:
    """Print a Scene (what every service exchanges) and the rule teacher's advice on it."""
    from telldrive.driving import (
        ConfigError,
        action_index,
        describe_scene,
        make_env,
        scene_from_env,
    )
    from telldrive.teachers import RuleTeacher

    (name,) = _scenarios(scenario)[:1]
    if steps < 0:
        fail(f"--steps must be >= 0, got {steps}")
    try:
        env = make_env(name, _env_config(env_config), seed=seed)
    except ConfigError as exc:
        fail(f"--env-config: {exc}")
    env.reset()
    teacher = RuleTeacher()
    for _ in range(steps):
        advice = teacher.advise_one(scene_from_env(env))
        _, _, terminated, truncated, _ = env.step(action_index(env, advice.action))
        if terminated or truncated:
            break
    scene = scene_from_env(env)
    if as_json:
        typer.echo(scene.model_dump_json(indent=2))
        return
    advice = teacher.advise_one(scene)
    typer.echo(describe_scene(scene))
    typer.echo("\nRule teacher:\n" + advice.reasoning)


@app.command("serve")
def serve_cmd(
    name: str = typer.Argument(..., help=f"service: {', '.join(SERVICES)}"),
    host: str = typer.Option("127.0.0.1", help="bind address"),
    port: int = typer.Option(8000, help="TCP port"),
) -> None:
    """Start a service (uvicorn) with settings from the environment."""
    if name not in SERVICES:
        fail(f"unknown service {name!r}; expected one of {', '.join(SERVICES)}")
    if not 0 < port < 65536:
        fail(f"--port must be in 1..65535, got {port}")
    module = f"services.{name}.app"
    if importlib.util.find_spec(f"services.{name}") is None:
        fail(f"service {name!r} is not implemented in this version")
    import uvicorn

    create_app = importlib.import_module(module).create_app
    uvicorn.run(create_app(), host=host, port=port, log_level="info")


def main() -> None:
    app()


if __name__ == "__main__":
    main()
