"""``telldrive train``: a run from the command line (its options, ``--set``, the backend)."""

from __future__ import annotations

import importlib
import importlib.util
import json
from pathlib import Path
from typing import Any

import typer

from telldrive.cli.common import (
    LLM_MODEL_HELP,
    LLM_URL_HELP,
    check_llm,
    fail,
    llm_run_settings,
    one_scenario,
    read_env_config,
)


def config_option(name: str, help: str | None = None) -> Any:
    """The ``telldrive train`` option of ``TrainConfig`` field ``name``: its default and its
    description come from the one declaration, ``TrainConfig``."""
    from telldrive.rl.config import TrainConfig

    field = TrainConfig.model_fields[name]
    return typer.Option(field.default, help=help or field.description)


def train_cmd(
    scenario: str | None = typer.Option(
        None, help="intersection, merge or highway (required unless --resume)"
    ),
    algo: str = config_option("algo"),
    teacher: str = config_option(
        "teacher",
        help="la-ppo teacher: rule (in-process), predictive (in-process, simulates each Scene "
        "forward: better advice, about 0.3 s per state on the intersection), remote (the "
        "teacher service's queue) or llm "
        "(an OpenAI-compatible endpoint, in-process: --llm-base-url, --llm-model, key in "
        "$TELLDRIVE_LLM_API_KEY)",
    ),
    llm_base_url: str | None = typer.Option(None, "--llm-base-url", help=LLM_URL_HELP),
    llm_model: str | None = typer.Option(None, "--llm-model", help=LLM_MODEL_HELP),
    steps: int = config_option("steps"),
    seed: int = config_option("seed"),
    num_envs: int = config_option("num_envs"),
    out: str | None = typer.Option(
        None,
        help="run directory, which must not hold a run yet (default: a new "
        "runs/<date>-<time>-<scenario>-<algo>)",
    ),
    env_config: str | None = typer.Option(None, "--env-config", help="JSON file of env overrides"),
    resume: str | None = typer.Option(None, "--resume", help="continue the run in this directory"),
    config_file: str | None = typer.Option(
        None,
        "--config",
        help="a new run with exactly the settings of this TrainConfig JSON (a run's "
        "config.json: its run again); the training options and --set are then refused",
    ),
    rollout_steps: int = config_option("rollout_steps"),
    batch_size: int = config_option("batch_size"),
    epochs: int = config_option("epochs"),
    eval_every: int = config_option("eval_every"),
    eval_episodes: int = config_option("eval_episodes"),
    guide_prob: float = config_option("guide_prob"),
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
    reflect_url: str | None = config_option("reflect_url"),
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
    from telldrive.rl import CheckpointError, TrainConfig
    from telldrive.rl.checkpoint import read_meta, run_dir
    from telldrive.rl.envs import probe_env
    from telldrive.rl.trainer import Trainer

    if videos < 0:
        fail(f"--videos must be >= 0, got {videos}")
    options: dict[str, Any] = {
        "registry": Path(registry) if registry else None,
        "redis_url": redis_url,
        "publish_always": publish_always,
        "videos": videos,
        "reflect_token": reflect_token or None,
    }
    # the training options, for --config (which takes them from its file)
    flags = {
        "--scenario": scenario, "--algo": algo, "--teacher": teacher, "--steps": steps,
        "--seed": seed, "--num-envs": num_envs, "--env-config": env_config,
        "--rollout-steps": rollout_steps, "--batch-size": batch_size, "--epochs": epochs,
        "--eval-every": eval_every, "--eval-episodes": eval_episodes, "--guide-prob": guide_prob,
        "--reflect-url": reflect_url, "--llm-base-url": llm_base_url, "--llm-model": llm_model,
        "--set": settings or None,
    }  # fmt: skip
    defaults = {flag: _default(flag) for flag in flags}
    if resume is not None and config_file is not None:
        fail("--config starts a new run and --resume continues one: give one of them")
    if resume is not None:
        try:
            run = run_dir(Path(resume))
            meta = read_meta(run / "checkpoints" / "last")
        except CheckpointError as exc:
            fail(f"--resume: {exc}")
        try:
            num_envs = int(meta["config"]["num_envs"])
        except (KeyError, TypeError, ValueError):
            fail(f"--resume: {resume!r} has a bad meta.json (no config.num_envs)")
        options |= _backend_options(backend, num_workers, ray_address, num_envs)
        try:
            trainer = Trainer.resume(run, progress=progress, **options)
        except CheckpointError as exc:
            fail(f"--resume: {exc}")
        if scenario is not None and one_scenario(scenario, "train") != trainer.cfg.scenario:
            fail(f"--scenario {scenario!r}: the run in --resume is for {trainer.cfg.scenario!r}")
    elif config_file is not None:
        given = [flag for flag, value in flags.items() if value != defaults[flag]]
        if given:
            fail(f"--config: {given[0]} is set in the file; edit the file, or leave --config out")
        try:
            cfg = TrainConfig.model_validate_json(Path(config_file).read_text())
        except OSError as exc:
            fail(f"--config: cannot read {config_file!r}: {exc.strerror or exc}")
        except ValidationError as exc:
            fail(f"--config: {config_file!r}: " + _config_error(exc).removeprefix("--"))
        try:
            check_config(cfg.scenario, cfg.env_config)
        except ConfigError as exc:
            fail(f"--config: {config_file!r}: env_config: {exc}")
        trainer = _new_trainer(cfg, out, progress, options, backend, num_workers, ray_address)
    elif scenario is None:
        fail("--scenario is required for a new run (or --resume DIR to continue one)")
    else:
        name = one_scenario(scenario, "train")
        # the values themselves are validated by TrainConfig, below
        if algo == "la-ppo" and teacher == "remote" and not redis_url:
            fail("--teacher remote needs --redis-url (the teacher service's queue)")
        overrides = read_env_config(env_config)
        try:
            check_config(name, overrides)
            cfg = TrainConfig(
                scenario=name,  # type: ignore[arg-type]
                algo=algo,  # type: ignore[arg-type]
                teacher=teacher,  # type: ignore[arg-type]
                teacher_redis_url=redis_url if teacher == "remote" else None,
                **llm_run_settings(teacher, llm_base_url, llm_model),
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
                **train_settings(settings),
            )
        except ConfigError as exc:
            fail(f"--env-config: {exc}")
        except ValidationError as exc:
            fail(_config_error(exc))
        try:
            probe_env(cfg).close()
        except ValueError as exc:
            fail(f"--env-config: {exc}")
        trainer = _new_trainer(cfg, out, progress, options, backend, num_workers, ray_address)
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


def train_settings(items: list[str]) -> dict[str, Any]:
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


def _default(flag: str) -> Any:
    """A training option's default (TrainConfig's, or none for the others)."""
    from telldrive.rl.config import TrainConfig

    if flag in ("--scenario", "--env-config", "--set"):  # no default: None when not given
        return None
    return TrainConfig.model_fields[flag.removeprefix("--").replace("-", "_")].default


def _new_trainer(
    cfg: Any,
    out: str | None,
    progress: bool,
    options: dict[str, Any],
    backend: str,
    num_workers: int | None,
    ray_address: str | None,
) -> Any:
    """A new run of ``cfg`` in ``out`` (or a fresh run dir): its LLM endpoint checked first."""
    from telldrive.rl.trainer import Trainer

    llm = None
    if cfg.algo == "la-ppo" and cfg.teacher == "llm":
        from telldrive.rl.teacher import make_teacher

        llm = make_teacher(cfg)
        check_llm(llm, "--teacher llm")
    options = options | _backend_options(backend, num_workers, ray_address, cfg.num_envs)
    run = _new_run_dir(out, cfg.scenario, cfg.algo)
    return Trainer(cfg, run, teacher=llm, progress=progress, **options)


def _config_error(exc: Any) -> str:
    """TrainConfig's first complaint, naming the option (``--steps: ...``)."""
    err = exc.errors()[0]
    if not err["loc"]:  # a check across fields: its message names the field
        return str(err["msg"]).removeprefix("Value error, ")
    field = str(err["loc"][0])
    if err["type"] == "literal_error":
        expected = str(err.get("ctx", {}).get("expected", "")).replace("'", "")
        msg = f"unknown {field} {err['input']!r}; expected {expected}"
    else:
        msg = str(err["msg"])
    return f"--{field.replace('_', '-')}: {msg}"


def _backend_options(
    backend: str, num_workers: int | None, ray_address: str | None, num_envs: int
) -> dict[str, Any]:
    """The rollout backend's options for the Trainer, checked (the run's config is the same
    on either backend)."""
    if backend not in ("local", "ray"):
        fail(f"--backend: unknown backend {backend!r}; expected local, ray")
    if backend == "local":
        return {"backend": "local"}
    if importlib.util.find_spec("ray") is None:
        fail("--backend ray needs Ray: pip install 'telldrive[ray]'")
    workers = num_envs if num_workers is None else num_workers
    if not 1 <= workers <= num_envs:
        fail(f"--num-workers must be between 1 and --num-envs ({num_envs}), got {workers}")
    return {"backend": "ray", "num_workers": workers, "ray_address": ray_address or None}
