"""``telldrive eval`` and ``telldrive scene``: policies and the teacher driving episodes."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import typer

from telldrive.cli.common import (
    LLM_MODEL_HELP,
    LLM_URL_HELP,
    fail,
    format_table,
    llm_teacher,
    one_scenario,
    parse_scenarios,
    read_env_config,
)


def eval_cmd(
    policy: str = typer.Option(
        "rule",
        help="rule (expert teacher), predictive (the Scene simulated forward; about 0.3 s a "
        "decision on the intersection, the rule teacher elsewhere), random, idm (highway-env), "
        "or llm (an OpenAI-compatible endpoint: --llm-base-url, --llm-model, key in "
        "$TELLDRIVE_LLM_API_KEY)",
    ),
    llm_base_url: str | None = typer.Option(None, "--llm-base-url", help=LLM_URL_HELP),
    llm_model: str | None = typer.Option(None, "--llm-model", help=LLM_MODEL_HELP),
    scenario: str | None = typer.Option(
        None,
        help="intersection, merge, highway, or all (default: the checkpoint's own scenario, "
        "else intersection)",
    ),
    episodes: int = typer.Option(20, help="episodes per scenario"),
    seed: int = typer.Option(0, help="episode k uses seed + k"),
    env_config: str | None = typer.Option(None, "--env-config", help="JSON file of env overrides"),
    as_json: bool = typer.Option(False, "--json", help="print JSON instead of a table"),
    progress: bool = typer.Option(True, help="show a progress bar on stderr"),
    checkpoint: str | None = typer.Option(
        None,
        "--checkpoint",
        help="evaluate a trained student: a checkpoint directory or its model.safetensors",
    ),
    record: str | None = typer.Option(
        None,
        "--record",
        help="write a video of every episode to this directory (MP4 with the 'video' extra, "
        "else GIF), captioned with the step, action, rule teacher's advice, lowest TTCP and "
        "outcome",
    ),
) -> None:
    """Evaluate a policy: success rate, return, speed, delta TTCP and decision time per step."""
    from tqdm import tqdm

    from telldrive.driving import ConfigError, check_config
    from telldrive.evaluation import POLICIES, evaluate

    if checkpoint is not None:
        policy = "checkpoint"
    elif policy not in POLICIES:
        fail(f"--policy: unknown policy {policy!r}; expected one of {', '.join(POLICIES)}")
    if episodes < 1:
        fail(f"--episodes must be >= 1, got {episodes}")
    if scenario is None:
        scenario = _checkpoint_scenario(checkpoint) if checkpoint else "intersection"
    names = parse_scenarios(scenario)
    overrides = read_env_config(env_config)
    for name in names:
        try:
            check_config(name, overrides)
        except ConfigError as exc:
            fail(f"--env-config: {exc}")
    # Every input is checked before the first episode (and before any progress bar).
    students = {n: _load_student(checkpoint, n, overrides) for n in names} if checkpoint else {}
    recording = _recording(
        record, "student" if checkpoint else policy, teacher_advice=policy != "rule"
    )
    llm = llm_teacher(llm_base_url, llm_model, "--policy llm") if policy == "llm" else None
    rows = []
    for name in names:
        bar = tqdm(
            total=episodes,
            desc=f"{name}/{policy}",
            unit="ep",
            disable=not progress,
            file=sys.stderr,
        )
        wins, done = 0, 0

        def tick(result: Any, bar: Any = bar) -> None:
            nonlocal wins, done
            wins, done = wins + int(result.success), done + 1
            bar.update(1)
            bar.set_postfix(success=f"{wins / done:.0%}")

        if name in students:
            summary = _evaluate_student(students[name], name, episodes, seed, tick, recording)
        else:
            summary = evaluate(
                name, policy, episodes, seed, overrides, progress=tick, record=recording, llm=llm
            )
        bar.close()
        rows.append(summary.as_dict())
    if as_json:
        typer.echo(json.dumps(rows, indent=2))
    else:
        from telldrive.evaluation import DECISION_TIMING

        typer.echo(format_table(rows) + f"\n\nDecision ms: {DECISION_TIMING}.")
    if recording is not None:
        typer.echo(f"{len(recording.written)} videos in {recording.directory}", err=as_json)
    if llm is not None:
        typer.echo(f"LLM teacher at {llm.url}: {llm.metrics.describe()}", err=as_json)
        llm.close()


def _recording(directory: str | None, name: str, teacher_advice: bool) -> Any:
    """The ``--record`` directory, checked writable before any episode runs."""
    if directory is None:
        return None
    from telldrive.evaluation import Recording
    from telldrive.video import VideoError

    try:
        return Recording(Path(directory), name, teacher_advice=teacher_advice)
    except VideoError as exc:
        fail(f"--record: {exc}")


def _checkpoint_scenario(path: str) -> str:
    from telldrive.rl import CheckpointError
    from telldrive.rl.checkpoint import read_meta

    try:
        return str(read_meta(path)["config"]["scenario"])
    except CheckpointError as exc:
        fail(f"--checkpoint: {exc}")
    except (KeyError, TypeError):
        fail(f"--checkpoint: {path!r} has a bad meta.json (no config.scenario)")


def _load_student(
    path: str, scenario: str, overrides: dict[str, Any]
) -> tuple[Any, Any, dict[str, Any]]:
    """The checkpoint at ``path`` (its directory or one of its files) for ``scenario``: the
    policy, its config, and the env config to evaluate it on; a CLI error if it does not fit."""
    from telldrive.driving import make_env
    from telldrive.rl import CheckpointError, load_checkpoint
    from telldrive.rl.checkpoint import read_meta

    try:
        trained = read_meta(path).get("config", {}).get("env_config", {})
    except CheckpointError as exc:
        fail(f"--checkpoint: {exc}")
    if isinstance(trained, dict) and "ego_state" in trained and "ego_state" not in overrides:
        # The observation layout is part of the model: evaluate it on the one it was trained on.
        overrides = {**overrides, "ego_state": trained["ego_state"]}
    space = make_env(scenario, overrides).observation_space
    try:
        policy, cfg, _, _, _ = load_checkpoint(path, scenario, space.shape)
    except CheckpointError as exc:
        fail(f"--checkpoint: {exc}")
    return policy, cfg, overrides


def _evaluate_student(
    student: tuple[Any, Any, dict[str, Any]],
    scenario: str,
    episodes: int,
    seed: int,
    tick: Any,
    record: Any = None,
) -> Any:
    from telldrive.evaluation import MAX_BATCH, policy_chooser, run_episodes, summarize

    policy, cfg, overrides = student
    chooser = policy_chooser(policy)
    # greedy: batched gives the same episodes (one by one when recording)
    results = list(
        run_episodes(scenario, chooser, episodes, seed, overrides, record=record, batch=MAX_BATCH)
    )
    for r in results:
        tick(r)
    return summarize(scenario, cfg.algo, seed, results)


def scene_cmd(
    scenario: str = typer.Option("intersection", help="intersection, merge or highway"),
    seed: int = typer.Option(0),
    steps: int = typer.Option(
        0, help="rule-teacher steps to drive before the snapshot (with --record, 0: the episode)"
    ),
    as_json: bool = typer.Option(False, "--json", help="the Scene as JSON instead of text"),
    env_config: str | None = typer.Option(None, "--env-config"),
    record: str | None = typer.Option(
        None,
        "--record",
        help="write a video of the teacher-driven steps to this directory (captioned with the "
        "step, action, lowest TTCP and outcome)",
    ),
    teacher_name: str = typer.Option(
        "rule", "--teacher", help="rule (the offline expert) or llm (an OpenAI-compatible endpoint)"
    ),
    llm_base_url: str | None = typer.Option(None, "--llm-base-url", help=LLM_URL_HELP),
    llm_model: str | None = typer.Option(None, "--llm-model", help=LLM_MODEL_HELP),
) -> None:
    """Print a Scene (what every service exchanges) and the rule teacher's advice on it."""
    from telldrive.driving import (
        ConfigError,
        action_index,
        describe_scene,
        make_env,
        scene_from_env,
    )
    from telldrive.evaluation import outcome_label
    from telldrive.teachers import RuleTeacher

    name = one_scenario(scenario, "scene")
    if steps < 0:
        fail(f"--steps must be >= 0, got {steps}")
    if teacher_name not in ("rule", "llm"):
        fail(f"--teacher: unknown teacher {teacher_name!r}; expected rule, llm")
    recording = _recording(record, "teacher", teacher_advice=False)
    try:
        env = make_env(
            name,
            read_env_config(env_config),
            seed=seed,
            render_mode="rgb_array" if recording is not None else None,
        )
    except ConfigError as exc:
        fail(f"--env-config: {exc}")
    env.reset()
    video = recording.start(env, name, seed) if recording is not None else None
    teacher: Any = (
        llm_teacher(llm_base_url, llm_model, "--teacher llm")
        if teacher_name == "llm"
        else RuleTeacher()
    )
    limit = steps if steps or video is None else None
    info: dict[str, Any] = {}
    done, k = False, 0
    while not done and (limit is None or k < limit):
        scene = scene_from_env(env)
        advice = teacher.advise_one(scene)
        if video is not None:
            video.decided(advice.action, None, scene.tau_min)
        _, _, terminated, truncated, info = env.step(action_index(env, advice.action))
        if video is not None:
            video.stepped()
        done, k = bool(terminated or truncated), k + 1
    path = None
    if video is not None:
        path = video.close(outcome_label(info) if done else f"stopped after {k} steps")
    scene = scene_from_env(env)
    if as_json:
        typer.echo(scene.model_dump_json(indent=2))
    else:
        advice = teacher.advise_one(scene)
        typer.echo(describe_scene(scene))
        if teacher_name == "llm":
            detail = f" ({advice.detail})" if advice.detail else ""
            typer.echo(f"\nLLM teacher ({advice.source}{detail}):\n" + advice.reasoning)
        else:
            typer.echo("\nRule teacher:\n" + advice.reasoning)
    if path is not None:
        typer.echo(f"video: {path}", err=as_json)
    if teacher_name == "llm":
        teacher.close()
