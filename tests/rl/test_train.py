"""Tiny real training runs: train, evaluate, resume, interrupt; checkpoints refuse bad input."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from typer.testing import CliRunner

from telldrive.cli import app
from telldrive.rl import CheckpointError, TrainConfig, load_checkpoint
from telldrive.rl.trainer import Trainer

#: Real training runs (tiny budgets, but the real trainer, envs and checkpoints).
pytestmark = pytest.mark.slow

TINY = {
    "steps": 60,
    "num_envs": 1,
    "rollout_steps": 30,
    "batch_size": 16,
    "epochs": 2,
    "eval_every": 30,
    "eval_episodes": 1,
    "teacher_fraction": 0.5,
    "env_config": {"duration": 8},
}


def records(run: Path) -> list[dict]:
    return [json.loads(line) for line in (run / "log.jsonl").read_text().splitlines()]


def strip_timing(rs: list[dict]) -> list[dict]:
    drop = {"sps", "learn_share", "decision_ms"}
    return [{k: v for k, v in r.items() if k not in drop} for r in rs]


@pytest.mark.parametrize("algo", ["la-ppo", "a-ppo", "v-ppo"])
def test_smoke_train_eval_for_every_algo(algo: str, tmp_path: Path) -> None:
    cfg = TrainConfig(scenario="intersection", algo=algo, seed=1, **TINY)  # type: ignore[arg-type]
    state = Trainer(cfg, tmp_path, progress=False).train()
    assert state.global_step == 60 and state.iteration == 2
    rs = records(tmp_path)
    train = [r for r in rs if r["type"] == "train"]
    evals = [r for r in rs if r["type"] == "eval"]
    assert len(train) == 2 and len(evals) == 2
    for key in ("approx_kl", "clipfrac", "entropy", "value_loss", "explained_variance", "sps"):
        assert key in train[-1]
    if algo == "la-ppo":
        assert train[0]["teacher_coverage"] == 1.0  # the rule teacher answers every state
        assert "kl_to_teacher" in train[-1] and "lagrange_multiplier" in train[-1]
    assert {"success_rate", "mean_return", "mean_speed", "decision_ms"} <= set(evals[-1])
    _, loaded_cfg, spec, _, _ = load_checkpoint(tmp_path / "checkpoints" / "last")
    assert loaded_cfg == cfg and spec.shape == (18, 7)  # Kinematics + ego-state rows
    result = CliRunner().invoke(
        app,
        [
            "eval",
            "--checkpoint",
            str(tmp_path / "checkpoints" / "last"),
            "--scenario",
            "intersection",
            "--episodes",
            "1",
            "--json",
            "--no-progress",
        ],
    )
    assert result.exit_code == 0, result.output
    assert json.loads(result.output)[0]["policy"] == algo


@pytest.mark.parametrize("algo", ["la-ppo", "a-ppo", "v-ppo"])
def test_resumed_run_matches_uninterrupted_run(algo: str, tmp_path: Path) -> None:
    cfg = TrainConfig(scenario="intersection", algo=algo, seed=3, **TINY)  # type: ignore[arg-type]
    full = Trainer(cfg, tmp_path / "full", progress=False)
    full.train()
    Trainer(cfg, tmp_path / "part", progress=False).train(max_iterations=1)
    resumed = Trainer.resume(tmp_path / "part", progress=False)
    assert resumed.state.iteration == 1
    resumed.train()
    a, b = strip_timing(records(tmp_path / "full")), strip_timing(records(tmp_path / "part"))
    assert [r for r in a if r["type"] == "train"] == [r for r in b if r["type"] == "train"]
    for (k, va), vb in zip(
        full.policy.state_dict().items(), resumed.policy.state_dict().values(), strict=True
    ):
        assert torch.equal(va, vb), k


def test_a_run_without_the_ego_state_trains_evaluates_and_resumes(tmp_path: Path) -> None:
    env_config = {"duration": 8, "ego_state": False}
    cfg = TrainConfig(
        scenario="intersection", algo="la-ppo", seed=2, **{**TINY, "env_config": env_config}
    )
    state = Trainer(cfg, tmp_path, progress=False).train()
    assert state.global_step == 60
    train = [r for r in records(tmp_path) if r["type"] == "train"]
    assert train[0]["teacher_coverage"] == 1.0
    ckpt = tmp_path / "checkpoints" / "last"
    _, _, spec, _, _ = load_checkpoint(ckpt)
    assert spec.shape == (10, 7)  # the Kinematics rows alone
    with pytest.raises(CheckpointError, match=r"shape \(10, 7\)"):
        load_checkpoint(ckpt, obs_shape=(18, 7))
    # eval picks the layout up from the checkpoint (the default env would give 18 rows)
    args = ["eval", "--checkpoint", str(ckpt), "--scenario", "intersection", "--episodes", "1"]
    result = CliRunner().invoke(app, [*args, "--json", "--no-progress"])
    assert result.exit_code == 0, result.output
    assert json.loads(result.output)[0]["episodes"] == 1


def test_a_checkpoint_from_before_the_ego_state_default_loads_evaluates_and_resumes(
    tmp_path: Path,
) -> None:
    cfg = TrainConfig(
        scenario="intersection",
        algo="v-ppo",
        **{**TINY, "env_config": {"duration": 8, "ego_state": False}},
    )
    Trainer(cfg, tmp_path, progress=False).train(max_iterations=1)
    ckpt = tmp_path / "checkpoints" / "last"
    # what a checkpoint written before ego_state was the default says: no key, 10 rows
    meta = json.loads((ckpt / "meta.json").read_text())
    meta["config"]["env_config"] = {"duration": 8}
    (ckpt / "meta.json").write_text(json.dumps(meta))
    _, loaded, spec, _, _ = load_checkpoint(ckpt)
    assert spec.shape == (10, 7) and loaded.env_config == {"duration": 8, "ego_state": False}
    args = ["eval", "--checkpoint", str(ckpt), "--scenario", "intersection", "--episodes", "1"]
    result = CliRunner().invoke(app, [*args, "--json", "--no-progress"])
    assert result.exit_code == 0, result.output
    resumed = CliRunner().invoke(app, ["train", "--resume", str(tmp_path), "--no-progress"])
    assert resumed.exit_code == 0, resumed.output
    _, _, spec, state, _ = load_checkpoint(ckpt)
    assert spec.shape == (10, 7) and state["global_step"] == 60


def test_checkpoint_for_another_scenario_or_shape_is_refused(tmp_path: Path) -> None:
    cfg = TrainConfig(scenario="intersection", algo="v-ppo", **{**TINY, "steps": 30})
    Trainer(cfg, tmp_path, progress=False).train()
    ckpt = tmp_path / "checkpoints" / "last"
    with pytest.raises(CheckpointError, match="scenario 'intersection', not 'merge'"):
        load_checkpoint(ckpt, scenario="merge")
    with pytest.raises(CheckpointError, match="shape"):
        load_checkpoint(ckpt, obs_shape=(5, 7))
    (ckpt / "model.safetensors").write_bytes(b"garbage")
    with pytest.raises(CheckpointError, match="unreadable weights"):
        load_checkpoint(ckpt)
    with pytest.raises(CheckpointError, match="no checkpoint"):
        load_checkpoint(tmp_path / "nowhere")


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--algo", "dqn"], "--algo: unknown algo 'dqn'"),
        (["--teacher", "oracle"], "--teacher: unknown teacher 'oracle'"),
        (["--steps", "0"], "--steps: Input should be greater than or equal to 1"),
        (["--teacher", "remote"], "--teacher remote needs --redis-url"),
        (["--resume", "/nonexistent-run"], "--resume: no checkpoint"),
        (["--set", "sigma_endd=1"], "--set: unknown setting 'sigma_endd'"),
        (["--set", "sigma_end=-1"], "--sigma-end: Input should be greater than 0"),
        (["--set", "steps=5"], "--set: 'steps' has an option of its own"),
        (["--set", "novalue"], "--set: expected KEY=VALUE"),
        (
            ["--set", "select_every=1000", "--set", "select_seed=10000"],
            "select_seed: validation seeds 10000-10099 overlap eval_seed's 10000-10004",
        ),
        (["--scenario", "all"], "--scenario: train takes one scenario"),
        (["--scenario", "merge,highway"], "run one train per scenario"),
    ],
)
def test_train_bad_input(args: list[str], message: str) -> None:
    result = CliRunner().invoke(app, ["train", "--scenario", "intersection", *args])
    assert result.exit_code == 2
    assert message in result.output and "Traceback" not in result.output


def test_train_refuses_an_env_config_the_default_batched_envs_cannot_simulate(
    tmp_path: Path,
) -> None:
    """Named at once, with the way out, and no run directory is left behind."""
    config = tmp_path / "env.json"
    config.write_text('{"show_trajectories": true}')
    out = tmp_path / "run"
    args = ["train", "--scenario", "merge", "--env-config", str(config), "--out", str(out)]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 2 and "Traceback" not in result.output
    assert "--env-config: simulation 'batched' does not record vehicle histories" in result.output
    assert '"simulation": "fast"' in result.output
    assert not out.exists()


def test_train_refuses_an_out_that_holds_a_run(tmp_path: Path) -> None:
    """Regression: a rerun with the same --out replaced the run's best checkpoint and appended a
    second run to its log."""
    cfg = TrainConfig(scenario="intersection", algo="v-ppo", seed=4, **TINY)
    Trainer(cfg, tmp_path, progress=False).train(max_iterations=1)
    before = {p: p.read_bytes() for p in tmp_path.rglob("*") if p.is_file()}
    result = CliRunner().invoke(
        app, ["train", "--scenario", "intersection", "--steps", "30", "--out", str(tmp_path)]
    )
    assert result.exit_code == 2, result.output
    assert f"--resume {tmp_path}" in result.output and "fresh --out" in result.output
    assert {p: p.read_bytes() for p in tmp_path.rglob("*") if p.is_file()} == before


def test_train_without_out_makes_a_new_run_dir_each_time(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    args = ["train", "--scenario", "intersection", "--algo", "v-ppo", "--steps", "20"]
    args += ["--num-envs", "1", "--rollout-steps", "20", "--batch-size", "10", "--epochs", "1"]
    args += ["--eval-episodes", "1", "--no-progress"]
    for _ in range(2):
        result = CliRunner().invoke(app, args)
        assert result.exit_code == 0, result.output
    runs = sorted((tmp_path / "runs").iterdir())
    assert len(runs) == 2 and all("-intersection-v-ppo" in r.name for r in runs)
    assert all((r / "checkpoints" / "last" / "meta.json").is_file() for r in runs)


def test_checkpoint_files_are_readable_by_other_users_and_paths_name_files(
    tmp_path: Path,
) -> None:
    """Regression: model.safetensors was written 0600 (and copied so into the registry), which
    a student running as another user could not read; and the file path a user naturally passes
    (``.../best/model.safetensors``) was "Not a directory"."""
    from telldrive import registry

    cfg = TrainConfig(scenario="intersection", algo="v-ppo", seed=4, **TINY)
    Trainer(cfg, tmp_path / "run", progress=False).train(max_iterations=1)
    last = tmp_path / "run" / "checkpoints" / "last"
    for f in ("model.safetensors", "meta.json"):
        assert (last / f).stat().st_mode & 0o777 == 0o644, f
    load_checkpoint(last / "model.safetensors")
    load_checkpoint(last / "meta.json")
    pointer = registry.publish(last / "model.safetensors", tmp_path / "reg", "intersection")
    published = registry.version_dir(tmp_path / "reg", "intersection", pointer.version)
    assert (published / "model.safetensors").stat().st_mode & 0o777 == 0o644
    resumed = Trainer.resume(last / "model.safetensors", progress=False)
    assert resumed.out == tmp_path / "run" and resumed.state.iteration == 1
    result = CliRunner().invoke(
        app,
        ["eval", "--checkpoint", str(last / "model.safetensors"), "--episodes", "1", "--json"],
    )
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout)[0]["scenario"] == "intersection"


def test_sigterm_leaves_a_loadable_checkpoint_and_an_intact_log(tmp_path: Path) -> None:
    cmd = [
        sys.executable,
        "-m",
        "telldrive.cli",
        "train",
        "--scenario",
        "intersection",
        "--algo",
        "v-ppo",
        "--steps",
        "100000",
        "--num-envs",
        "1",
        "--rollout-steps",
        "30",
        "--batch-size",
        "16",
        "--epochs",
        "1",
        "--eval-every",
        "1000000",
        "--no-progress",
        "--out",
        str(tmp_path),
    ]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.time() + 120
    while not (tmp_path / "checkpoints" / "last" / "meta.json").exists():
        assert time.time() < deadline and proc.poll() is None, (
            proc.stderr.read() if proc.stderr else ""
        )
        time.sleep(0.2)
    os.kill(proc.pid, signal.SIGTERM)
    proc.wait(timeout=60)
    load_checkpoint(tmp_path / "checkpoints" / "last")
    rs = records(tmp_path)  # every line parses
    assert rs and all(r["type"] in ("train", "eval", "publish") for r in rs)


def test_new_best_checkpoint_is_published_to_the_registry(tmp_path: Path) -> None:
    from telldrive.registry import current

    cfg = TrainConfig(scenario="intersection", algo="v-ppo", **{**TINY, "steps": 30})
    trainer = Trainer(cfg, tmp_path / "run", progress=False, registry=tmp_path / "registry")
    trainer.train()
    pointer = current(tmp_path / "registry", "intersection")
    assert pointer is not None and pointer.version == 1
    assert any(r["type"] == "publish" for r in records(tmp_path / "run"))


def test_publish_by_hand_records_the_checkpoints_own_evaluation(tmp_path: Path) -> None:
    """A hand-published version used to get no score, and then no trained best ever replaced
    it: the checkpoint now records the evaluation of its own policy, and publish uses it."""
    from telldrive.registry import current

    cfg = TrainConfig(scenario="intersection", algo="v-ppo", **{**TINY, "steps": 30})
    Trainer(cfg, tmp_path / "run", progress=False).train()
    (ev,) = [r for r in records(tmp_path / "run") if r["type"] == "eval"]
    meta = json.loads((tmp_path / "run" / "checkpoints" / "best" / "meta.json").read_text())
    assert meta["eval"]["step"] == 30 and meta["eval"]["success_rate"] == ev["success_rate"]
    assert meta["eval"]["mean_return"] == ev["mean_return"] and meta["eval"]["episodes"] == 1
    best = str(tmp_path / "run" / "checkpoints" / "best")
    reg = str(tmp_path / "registry")
    result = CliRunner().invoke(
        app, ["publish", best, "--scenario", "intersection", "--registry", reg]
    )
    assert result.exit_code == 0, result.output
    assert "score from the checkpoint's evaluation (1 episodes at step 30)" in result.output
    pointer = current(reg, "intersection")
    assert pointer is not None and pointer.score is not None
    assert pointer.score.success_rate == ev["success_rate"]
    assert pointer.score.mean_return == pytest.approx(ev["mean_return"])
    # a checkpoint without its own evaluation is published without a score, and says so
    del meta["eval"]
    (tmp_path / "run" / "checkpoints" / "best" / "meta.json").write_text(json.dumps(meta))
    again = CliRunner().invoke(
        app, ["publish", best, "--scenario", "intersection", "--registry", reg]
    )
    assert again.exit_code == 0 and "records no evaluation of its own" in again.output


def test_validation_episodes_choose_the_best_checkpoint_and_change_no_training_number(
    tmp_path: Path,
) -> None:
    plain = TrainConfig(scenario="intersection", algo="la-ppo", seed=2, **{**TINY, "steps": 90})
    chosen = TrainConfig.model_validate(
        {**plain.model_dump(), "select_every": 60, "select_episodes": 3}
    )
    Trainer(plain, tmp_path / "plain", progress=False).train()
    Trainer(chosen, tmp_path / "chosen", progress=False).train()
    rs = records(tmp_path / "chosen")
    # the same training, evaluations and reflection, with the selections beside them
    assert strip_timing([r for r in rs if r["type"] != "select"]) == strip_timing(
        records(tmp_path / "plain")
    )
    selects = [r for r in rs if r["type"] == "select"]
    assert [r["step"] for r in selects] == [60, 90]  # every 60 steps, and at the end
    assert all((r["episodes"], r["seed"]) == (3, 30_000) for r in selects)
    chosen_one = max(selects, key=lambda r: (r["success_rate"], r["mean_return"]))
    meta = json.loads((tmp_path / "chosen" / "checkpoints" / "best" / "meta.json").read_text())
    assert meta["eval"]["step"] == chosen_one["step"]
    assert (meta["eval"]["episodes"], meta["eval"]["seed"]) == (3, 30_000)
    assert meta["eval"]["success_rate"] == chosen_one["success_rate"]


def test_set_reaches_the_run_config(tmp_path: Path) -> None:
    result = CliRunner().invoke(
        app,
        [
            "train", "--scenario", "intersection", "--algo", "la-ppo", "--steps", "20",
            "--num-envs", "1", "--rollout-steps", "20", "--batch-size", "10", "--epochs", "1",
            "--eval-episodes", "1", "--no-progress", "--out", str(tmp_path),
            "--set", "sigma_end=0.4", "--set", "lagrange_lr=0.02", "--set", "relax_until=0.8",
        ],
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    cfg = json.loads((tmp_path / "config.json").read_text())
    assert (cfg["sigma_end"], cfg["lagrange_lr"], cfg["relax_until"]) == (0.4, 0.02, 0.8)


def test_cli_resume_needs_no_scenario_and_refuses_another(tmp_path: Path) -> None:
    cfg = TrainConfig(scenario="intersection", algo="v-ppo", seed=4, **TINY)
    Trainer(cfg, tmp_path, progress=False).train(max_iterations=1)
    run = CliRunner()
    wrong = run.invoke(app, ["train", "--resume", str(tmp_path), "--scenario", "merge"])
    assert wrong.exit_code == 2 and "is for 'intersection'" in wrong.output
    result = run.invoke(app, ["train", "--resume", str(tmp_path), "--no-progress"])
    assert result.exit_code == 0, result.output
    _, _, _, state, _ = load_checkpoint(tmp_path / "checkpoints" / "last")
    assert state["global_step"] == 60
    missing = run.invoke(app, ["train", "--algo", "v-ppo"])
    assert missing.exit_code == 2 and "--scenario is required" in missing.output


def test_config_runs_a_runs_settings_again(tmp_path: Path) -> None:
    """``telldrive train --config RUN/config.json`` trains the same run again: the same config
    and the same training records; the options the file holds are refused beside it."""
    tiny = [
        "--steps",
        "64",
        "--rollout-steps",
        "32",
        "--batch-size",
        "16",
        "--epochs",
        "1",
        "--eval-every",
        "32",
    ]
    tiny += ["--eval-episodes", "1", "--num-envs", "1", "--seed", "4"]
    first = CliRunner().invoke(
        app, ["train", "--scenario", "merge", *tiny, "--out", str(tmp_path / "a"), "--no-progress"]
    )
    assert first.exit_code == 0, first.output
    config = tmp_path / "a" / "config.json"
    again = CliRunner().invoke(
        app, ["train", "--config", str(config), "--out", str(tmp_path / "b"), "--no-progress"]
    )
    assert again.exit_code == 0, again.output
    rerun = json.loads((tmp_path / "b" / "config.json").read_text())
    assert rerun == json.loads(config.read_text())
    a, b = strip_timing(records(tmp_path / "a")), strip_timing(records(tmp_path / "b"))
    assert [r for r in a if r["type"] == "train"] == [r for r in b if r["type"] == "train"]
    refused = CliRunner().invoke(app, ["train", "--config", str(config), "--seed", "5"])
    assert refused.exit_code == 2 and "--config: --seed is set in the file" in refused.output
    (tmp_path / "bad.json").write_text('{"scenario": "merge", "stepz": 3}')
    bad = CliRunner().invoke(app, ["train", "--config", str(tmp_path / "bad.json")])
    assert bad.exit_code == 2 and "stepz: Extra inputs are not permitted" in bad.output


def test_a_separate_critic_trains_and_its_checkpoint_loads_with_its_value(tmp_path: Path) -> None:
    cfg = TrainConfig(scenario="merge", algo="la-ppo", seed=2, critic="separate", **TINY)  # type: ignore[arg-type]
    trainer = Trainer(cfg, tmp_path, progress=False)
    trainer.train()
    policy, loaded, spec, _, _ = load_checkpoint(tmp_path / "checkpoints" / "last")
    assert loaded.critic == "separate" and policy.f_v is not None
    x = torch.rand(4, *spec.shape)
    with torch.no_grad():
        want, got = trainer.policy(x), policy(x)
    assert torch.equal(want.value, got.value) and torch.equal(want.logits, got.logits)
