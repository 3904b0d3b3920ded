"""What every ``telldrive`` command shares: one ``fail``, the scenario and env-config options, the
result table, the in-process LLM teacher's options."""

from __future__ import annotations

from typing import Any, NoReturn

import typer

from telldrive.schemas import SCENARIOS

LLM_URL_HELP = "OpenAI-compatible endpoint's base URL (default: $TELLDRIVE_LLM_BASE_URL)"


LLM_MODEL_HELP = "the LLM's model name (default: $TELLDRIVE_LLM_MODEL, else gpt-4o-mini)"


def fail(message: str, code: int = 2) -> NoReturn:
    """One line on stderr, a non-zero exit, never a traceback."""
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(code)


def parse_scenarios(value: str) -> list[str]:
    if value == "all":
        return list(SCENARIOS)
    names = [v.strip() for v in value.split(",") if v.strip()]
    for n in names:
        if n not in SCENARIOS:
            fail(f"--scenario: unknown scenario {n!r}; expected one of {', '.join(SCENARIOS)}, all")
    return names


def one_scenario(value: str, command: str) -> str:
    """The single scenario a command such as ``train`` takes; ``all`` and lists are refused."""
    names = parse_scenarios(value)
    if len(names) != 1:
        fail(
            f"--scenario: {command} takes one scenario ({', '.join(SCENARIOS)}), got {value!r}"
            + (f"; run one {command} per scenario" if len(names) > 1 else "")
        )
    return names[0]


def read_env_config(path: str | None) -> dict[str, Any]:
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


def llm_teacher(base_url: str | None, model: str | None, option: str, **kw: Any) -> Any:
    """The in-process LLM teacher, its endpoint probed first: an unreachable one is a CLI
    error naming the URL and the cause, before any episode."""
    from telldrive.teachers.llm import LLMConfigError, LLMTeacher, llm_config

    try:
        config = llm_config(base_url, model)
    except LLMConfigError as exc:
        fail(f"{option}: {exc}")
    teacher = LLMTeacher(config, **kw)
    check_llm(teacher, option)
    return teacher


def llm_run_settings(teacher: str, base_url: str | None, model: str | None) -> dict[str, Any]:
    """The LLM endpoint a run records (resolved from the environment; never the key)."""
    if teacher != "llm":
        return {}
    from telldrive.teachers.llm import LLMConfigError, run_settings

    try:
        return run_settings(base_url, model)
    except LLMConfigError as exc:
        fail(f"--teacher llm: {exc}")


def check_llm(teacher: Any, option: str) -> None:
    from telldrive.teachers.llm import LLMUnreachable

    try:
        teacher.check()
    except LLMUnreachable as exc:
        teacher.close()
        fail(f"{option}: {exc}")
