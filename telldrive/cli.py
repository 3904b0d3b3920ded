"""The ``telldrive`` command."""

from __future__ import annotations

import importlib
import importlib.util
import json
import sys
from pathlib import Path
from typing import Any, NoReturn

import typer

from telldrive.cli_experiment import experiment_cmd
from telldrive.cli_memory import memory_app
from telldrive.cli_student import publish_cmd
from telldrive.cli_teacher import teacher_app
from telldrive.cli_up import up_cmd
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
app.add_typer(memory_app, name="memory")
app.command("publish")(publish_cmd)
app.command("up")(up_cmd)
app.add_typer(teacher_app, name="teacher")
app.command("experiment")(experiment_cmd)

SERVICES = ("memory", "teacher", "student", "trainer", "dashboard")


LLM_URL_HELP = "OpenAI-compatible endpoint's base URL (default: $TELLDRIVE_LLM_BASE_URL)"
LLM_MODEL_HELP = "the LLM's model name (default: $TELLDRIVE_LLM_MODEL, else gpt-4o-mini)"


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


def _one_scenario(value: str, command: str) -> str:
    """The single scenario a command such as ``train`` takes; ``all`` and lists are refused."""
    names = _scenarios(value)
    if len(names) != 1:
        fail(
            f"--scenario: {command} takes one scenario ({', '.join(SCENARIOS)}), got {value!r}"
            + (f"; run one {command} per scenario" if len(names) > 1 else "")
        )
    return names[0]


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
    policy: str = typer.Option(
        "rule",
        help="rule (expert teacher), random, idm (highway-env), or llm (an OpenAI-compatible "
        "endpoint: --llm-base-url, --llm-model, key in $TELLDRIVE_LLM_API_KEY)",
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
    names = _scenarios(scenario)
    overrides = _env_config(env_config)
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
    llm = _llm_teacher(llm_base_url, llm_model, "--policy llm") if policy == "llm" else None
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


def _llm_teacher(base_url: str | None, model: str | None, option: str, **kw: Any) -> Any:
    """The in-process LLM teacher, its endpoint probed first: an unreachable one is a CLI
    error naming the URL and the cause, before any episode."""
    from telldrive.teachers.llm import LLMConfigError, LLMTeacher, llm_config

    try:
        config = llm_config(base_url, model)
    except LLMConfigError as exc:
        fail(f"{option}: {exc}")
    teacher = LLMTeacher(config, **kw)
    _check_llm(teacher, option)
    return teacher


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
    from telldrive.evaluation import run_episodes, summarize
    from telldrive.rl.trainer import policy_chooser

    policy, cfg, overrides = student
    results = []
    chooser = policy_chooser(policy)
    for r in run_episodes(scenario, chooser, episodes, seed, overrides, record=record):
        results.append(r)
        tick(r)
    return summarize(scenario, cfg.algo, seed, results)


@app.command("scene")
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

    name = _one_scenario(scenario, "scene")
    if steps < 0:
        fail(f"--steps must be >= 0, got {steps}")
    if teacher_name not in ("rule", "llm"):
        fail(f"--teacher: unknown teacher {teacher_name!r}; expected rule, llm")
    recording = _recording(record, "teacher", teacher_advice=False)
    try:
        env = make_env(
            name,
            _env_config(env_config),
            seed=seed,
            render_mode="rgb_array" if recording is not None else None,
        )
    except ConfigError as exc:
        fail(f"--env-config: {exc}")
    env.reset()
    video = recording.start(env, name, seed) if recording is not None else None
    teacher: Any = (
        _llm_teacher(llm_base_url, llm_model, "--teacher llm")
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


@app.command("train")
def train_cmd(
    scenario: str | None = typer.Option(
        None, help="intersection, merge or highway (required unless --resume)"
    ),
    algo: str = typer.Option("la-ppo", help="la-ppo (teacher-guided, ours), a-ppo, v-ppo"),
    teacher: str = typer.Option(
        "rule",
        help="la-ppo teacher: rule (in-process), remote (the teacher service's queue) or llm "
        "(an OpenAI-compatible endpoint, in-process: --llm-base-url, --llm-model, key in "
        "$TELLDRIVE_LLM_API_KEY)",
    ),
    llm_base_url: str | None = typer.Option(None, "--llm-base-url", help=LLM_URL_HELP),
    llm_model: str | None = typer.Option(None, "--llm-model", help=LLM_MODEL_HELP),
    steps: int = typer.Option(100_000, help="total env steps"),
    seed: int = typer.Option(0),
    num_envs: int = typer.Option(2, "--num-envs", help="parallel envs"),
    out: str | None = typer.Option(
        None,
        help="run directory, which must not hold a run yet (default: a new "
        "runs/<date>-<time>-<scenario>-<algo>)",
    ),
    env_config: str | None = typer.Option(None, "--env-config", help="JSON file of env overrides"),
    resume: str | None = typer.Option(None, "--resume", help="continue the run in this directory"),
    rollout_steps: int = typer.Option(1600, help="steps per rollout, all envs together"),
    batch_size: int = typer.Option(128),
    epochs: int = typer.Option(10),
    eval_every: int = typer.Option(500, help="env steps between evaluations"),
    eval_episodes: int = typer.Option(5),
    guide_prob: float = typer.Option(0.0, help="la-ppo: act on the teacher's advice at first"),
    progress: bool = typer.Option(True, help="progress bar on stderr"),
    registry: str | None = typer.Option(
        None, "--registry", help="publish every new best checkpoint to this model registry"
    ),
    redis_url: str | None = typer.Option(
        None, "--redis-url", help="Redis: announce publications; the remote teacher's queue"
    ),
    publish_always: bool = typer.Option(
        False,
        "--publish-always",
        help="publish each new best even if the served version scored better",
    ),
    reflect_url: str | None = typer.Option(
        None, "--reflect-url", help="teacher service: flagged evaluation episodes to its /reflect"
    ),
    videos: int = typer.Option(
        0,
        "--videos",
        help="record an evaluation episode of every new best checkpoint to RUN/videos, keeping "
        "the newest N (0: none)",
    ),
    reflect_token: str | None = typer.Option(
        None,
        "--reflect-token",
        envvar=["TELLDRIVE_REFLECT_TOKEN", "TELLDRIVE_API_TOKEN"],
        show_envvar=False,
        help="bearer token for /reflect (default: $TELLDRIVE_REFLECT_TOKEN, $TELLDRIVE_API_TOKEN)",
    ),
    settings: list[str] = typer.Option(
        [],
        "--set",
        help="any training setting as KEY=VALUE (repeatable; JSON values), e.g. "
        "--set sigma_end=0.5 --set lagrange_lr=0.02; keys: the fields of TrainConfig",
    ),
    backend: str = typer.Option(
        "local",
        "--backend",
        envvar="TELLDRIVE_TRAIN_BACKEND",
        help="where rollouts run: local (this process and its env workers) or ray (Ray actors)",
    ),
    num_workers: int | None = typer.Option(
        None,
        "--num-workers",
        envvar="TELLDRIVE_TRAIN_NUM_WORKERS",
        help="ray: rollout workers (actors) sharing the --num-envs envs (default: one per env)",
    ),
    ray_address: str | None = typer.Option(
        None,
        "--ray-address",
        envvar="TELLDRIVE_RAY_ADDRESS",
        help="ray: the cluster (HOST:6379 on a node, ray://HOST:10001 from outside; "
        "default: $RAY_ADDRESS, else a local Ray)",
    ),
) -> None:
    """Train a student with PPO; la-ppo is guided by the teacher for the first 10% of steps."""
    from pydantic import ValidationError

    from telldrive.driving import ConfigError, check_config
    from telldrive.rl import ALGOS, CheckpointError, TrainConfig
    from telldrive.rl.trainer import Trainer

    if videos < 0:
        fail(f"--videos must be >= 0, got {videos}")
    if resume is not None:
        try:
            trainer = Trainer.resume(Path(resume), progress=progress)
        except CheckpointError as exc:
            fail(f"--resume: {exc}")
        if scenario is not None and _one_scenario(scenario, "train") != trainer.cfg.scenario:
            fail(f"--scenario {scenario!r}: the run in --resume is for {trainer.cfg.scenario!r}")
    elif scenario is None:
        fail("--scenario is required for a new run (or --resume DIR to continue one)")
    else:
        name = _one_scenario(scenario, "train")
        if algo not in ALGOS:
            fail(f"--algo: unknown algo {algo!r}; expected one of {', '.join(ALGOS)}")
        if algo == "la-ppo" and teacher not in ("rule", "remote", "llm"):
            fail(f"--teacher: unknown teacher {teacher!r}; expected rule, remote, llm")
        if algo == "la-ppo" and teacher == "remote" and not redis_url:
            fail("--teacher remote needs --redis-url (the teacher service's queue)")
        if steps < 1:
            fail(f"--steps must be >= 1, got {steps}")
        overrides = _env_config(env_config)
        try:
            check_config(name, overrides)
            cfg = TrainConfig(
                scenario=name,  # type: ignore[arg-type]
                algo=algo,
                teacher=teacher,  # type: ignore[arg-type]
                teacher_redis_url=redis_url if teacher == "remote" else None,
                **_llm_settings(teacher, llm_base_url, llm_model),
                steps=steps,
                seed=seed,
                num_envs=num_envs,
                env_config=overrides,
                rollout_steps=rollout_steps,
                batch_size=batch_size,
                epochs=epochs,
                eval_every=eval_every,
                eval_episodes=eval_episodes,
                guide_prob=guide_prob,
                reflect_url=reflect_url,
                **_train_settings(settings),
            )
        except ConfigError as exc:
            fail(f"--env-config: {exc}")
        except ValidationError as exc:
            err = exc.errors()[0]
            fail(
                f"--{str(err['loc'][0]).replace('_', '-')}: {err['msg']}"
                if err["loc"]
                else err["msg"]
            )
        llm = None
        if cfg.algo == "la-ppo" and cfg.teacher == "llm":
            from telldrive.rl.trainer import make_teacher

            llm = make_teacher(cfg)
            _check_llm(llm, "--teacher llm")
        trainer = Trainer(cfg, _new_run_dir(out, name, algo), teacher=llm, progress=progress)
    trainer.registry = Path(registry) if registry else None
    trainer.redis_url = redis_url
    trainer.publish_always = publish_always
    trainer.videos = videos
    trainer.reflect_token = reflect_token or None
    _set_backend(trainer, backend, num_workers, ray_address)
    try:
        state = trainer.train()
    finally:
        close = getattr(trainer.teacher, "close", None)
        if callable(close):
            close()
    typer.echo(
        f"{trainer.cfg.algo} on {trainer.cfg.scenario}: {state.global_step} steps, "
        f"best eval success {max(state.best_success, 0):.0%}, run in {trainer.out}"
    )
    metrics = getattr(trainer.teacher, "metrics", None)
    if trainer.cfg.teacher == "llm" and metrics is not None:
        typer.echo(f"LLM teacher: {metrics.describe()}")


def _llm_settings(teacher: str, base_url: str | None, model: str | None) -> dict[str, Any]:
    """The LLM endpoint a run records (resolved from the environment; never the key)."""
    if teacher != "llm":
        return {}
    from telldrive.teachers.llm import LLMConfigError, llm_config

    try:
        c = llm_config(base_url, model)
    except LLMConfigError as exc:
        fail(f"--teacher llm: {exc}")
    return {
        "llm_base_url": c.openai_base_url,
        "llm_model": c.openai_model,
        "llm_prompt": c.prompt_version,
        "llm_max_tokens": c.max_tokens,
    }


def _check_llm(teacher: Any, option: str) -> None:
    from telldrive.teachers.llm import LLMUnreachable

    try:
        teacher.check()
    except LLMUnreachable as exc:
        teacher.close()
        fail(f"{option}: {exc}")


@app.command("plot")
def plot_cmd(
    runs: list[str] = typer.Argument(..., help="training run directories (or their log.jsonl)"),
    out: str = typer.Option("curves.png", "--out", help="the PNG to write"),
    force: bool = typer.Option(False, "--force", help="replace --out if it exists"),
) -> None:
    """Write the learning curves of one or more runs to a PNG (from their log.jsonl)."""
    from telldrive.plots import PlotError, plot_runs

    path = Path(out)
    if path.suffix.lower() != ".png":
        fail(f"--out: {out!r} must end in .png")
    if path.exists() and not force:
        fail(f"--out: {out!r} exists; pass --force to replace it")
    try:
        written = plot_runs([Path(r) for r in runs], path)
    except PlotError as exc:
        fail(str(exc))
    except OSError as exc:
        fail(f"--out: cannot write {out!r}: {exc.strerror or exc}")
    typer.echo(f"curves of {len(runs)} run(s): {written}")


def _new_run_dir(out: str | None, scenario: str, algo: str) -> Path:
    """``--out``, or a fresh timestamped name; never a directory that holds a run already."""
    import time

    from telldrive.rl.checkpoint import holds_run

    if out is not None:
        if holds_run(out):
            fail(
                f"--out: {out!r} holds a run already; continue it with --resume {out}, or "
                "choose a fresh --out (leave it out for a new timestamped name)"
            )
        return Path(out)
    base = Path("runs") / f"{time.strftime('%Y%m%d-%H%M%S')}-{scenario}-{algo}"
    path, k = base, 1
    while path.exists():
        k += 1
        path = base.with_name(f"{base.name}-{k}")
    return path


#: TrainConfig fields that ``telldrive train`` sets from options of their own.
_OWN_OPTIONS = (
    "scenario",
    "algo",
    "teacher",
    "teacher_redis_url",
    "steps",
    "seed",
    "num_envs",
    "env_config",
    "rollout_steps",
    "batch_size",
    "epochs",
    "eval_every",
    "eval_episodes",
    "guide_prob",
    "reflect_url",
)


def _train_settings(items: list[str]) -> dict[str, Any]:
    """``--set KEY=VALUE`` pairs: VALUE is JSON (numbers, true/false, null), else a string."""
    from telldrive.rl import TrainConfig

    fields = TrainConfig.model_fields
    out: dict[str, Any] = {}
    for item in items:
        key, sep, raw = item.partition("=")
        key = key.strip().replace("-", "_")
        if not sep or not key:
            fail(f"--set: expected KEY=VALUE, got {item!r}")
        if key not in fields:
            fail(
                f"--set: unknown setting {key!r}; see `telldrive train --help` and docs/training.md"
            )
        if key in _OWN_OPTIONS:
            fail(f"--set: {key!r} has an option of its own (see `telldrive train --help`)")
        try:
            out[key] = json.loads(raw)
        except json.JSONDecodeError:
            out[key] = raw
    return out


def _set_backend(
    trainer: Any, backend: str, num_workers: int | None, ray_address: str | None
) -> None:
    """Check the rollout backend's options (the run's config is the same on either)."""
    if backend not in ("local", "ray"):
        fail(f"--backend: unknown backend {backend!r}; expected local, ray")
    num_envs = trainer.cfg.num_envs
    if backend == "ray":
        if importlib.util.find_spec("ray") is None:
            fail("--backend ray needs Ray: pip install 'telldrive[ray]'")
        workers = num_envs if num_workers is None else num_workers
        if not 1 <= workers <= num_envs:
            fail(f"--num-workers must be between 1 and --num-envs ({num_envs}), got {workers}")
        trainer.num_workers = workers
        trainer.ray_address = ray_address or None
    trainer.backend = backend


@app.command("serve")
def serve_cmd(
    name: str = typer.Argument(..., help=f"service: {', '.join(SERVICES)}"),
    host: str | None = typer.Option(None, help="bind address (default: the service's settings)"),
    port: int | None = typer.Option(None, help="TCP port (default: the service's settings)"),
    access_log: bool = typer.Option(
        False, help="log every request (costly on the student's hot path)"
    ),
) -> None:
    """Start a service (uvicorn); settings come from the environment (TELLDRIVE_<NAME>_*)."""
    if name not in SERVICES:
        fail(f"unknown service {name!r}; expected one of {', '.join(SERVICES)}")
    if port is not None and not 0 < port < 65536:
        fail(f"--port must be in 1..65535, got {port}")
    if importlib.util.find_spec(f"services.{name}") is None:
        fail(f"service {name!r} is not implemented in this version")
    import uvicorn
    from pydantic import ValidationError

    try:
        application = importlib.import_module(f"services.{name}.app").create_app()
    except ValidationError as exc:
        err = exc.errors()[0]
        fail(f"settings of {name}: {'.'.join(str(p) for p in err['loc'])}: {err['msg']}")
    settings = getattr(application.state, "settings", None)
    bind = host or str(getattr(settings, "host", "127.0.0.1"))
    tcp = port or int(getattr(settings, "port", 8000))
    uvicorn.run(application, host=bind, port=tcp, log_level="info", access_log=access_log)


def main() -> None:
    app()


if __name__ == "__main__":
    main()
