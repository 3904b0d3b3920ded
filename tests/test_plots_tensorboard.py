"""`telldrive plot` (learning curves from log.jsonl, no server) and the TensorBoard scalars
of a real tiny run, under Stable-Baselines3's tag names."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from PIL import Image
from typer.testing import CliRunner

from telldrive.cli import app
from telldrive.plots import read_curves
from telldrive.rl import TrainConfig
from telldrive.rl.trainer import Trainer, tensorboard_scalars

runner = CliRunner()


def write_log(run: Path, success: list[float]) -> None:
    run.mkdir(parents=True)
    lines = []
    for k, s in enumerate(success):
        step = 1600 * (k + 1)
        lines.append({"type": "train", "step": step, "ep_return": 2.0 + s, "ep_success": s})
        lines.append({"type": "eval", "step": step, "success_rate": s, "mean_return": 3 * s})
        lines.append({"type": "publish", "step": step, "version": 1})
    text = "\n".join(json.dumps(x) for x in lines) + '\n{"type": "train", "st'  # being written
    (run / "log.jsonl").write_text(text)


def test_plot_writes_the_curves_of_several_runs(tmp_path: Path) -> None:
    write_log(tmp_path / "a", [0.2, 0.5, 0.8])
    write_log(tmp_path / "b", [0.1, 0.1])
    curves = read_curves(tmp_path / "a")
    assert curves[("eval", "success_rate")] == [(1600.0, 0.2), (3200.0, 0.5), (4800.0, 0.8)]
    assert curves[("train", "ep_return")][-1] == (4800.0, 2.8)
    out = tmp_path / "fig" / "curves.png"
    result = runner.invoke(
        app, ["plot", str(tmp_path / "a"), str(tmp_path / "b"), "--out", str(out)]
    )
    assert result.exit_code == 0, result.output
    with Image.open(out) as im:
        assert im.format == "PNG" and im.width > 600 and im.height > 400
    # never overwrites without --force; bad input is one line and exit 2
    again = runner.invoke(app, ["plot", str(tmp_path / "a"), "--out", str(out)])
    assert again.exit_code == 2 and "exists; pass --force" in again.output
    assert (
        runner.invoke(app, ["plot", str(tmp_path / "a"), "--out", str(out), "--force"]).exit_code
        == 0
    )
    for args, message in (
        ([str(tmp_path / "missing")], "has no log.jsonl"),
        ([str(tmp_path / "a"), "--out", str(tmp_path / "c.svg")], "must end in .png"),
    ):
        bad = runner.invoke(app, ["plot", *args])
        assert bad.exit_code == 2 and message in bad.output and "Traceback" not in bad.output
    (tmp_path / "empty").mkdir()
    (tmp_path / "empty" / "log.jsonl").write_text("")
    bad = runner.invoke(app, ["plot", str(tmp_path / "empty"), "--out", str(tmp_path / "e.png")])
    assert bad.exit_code == 2 and "no training or evaluation record" in bad.output


def test_log_keys_map_to_sb3_tags() -> None:
    tags = tensorboard_scalars(
        {"type": "train", "step": 5, "ep_return": 1.5, "entropy": 1.2, "pg_loss": 0.1,
         "clipfrac": 0.2, "sps": 80.0, "kl_to_teacher": 0.3, "ep_success": None, "ok": True}
    )  # fmt: skip
    assert tags["rollout/ep_rew_mean"] == 1.5 and tags["time/fps"] == 80.0
    assert tags["train/entropy_loss"] == -1.2 and tags["train/clip_fraction"] == 0.2
    assert tags["train/policy_gradient_loss"] == 0.1 and tags["train/kl_to_teacher"] == 0.3
    assert "train/ep_success" not in tags and "train/ok" not in tags and "train/step" not in tags
    evals = tensorboard_scalars({"type": "eval", "step": 5, "success_rate": 0.5, "mean_return": 2})
    assert evals == {"eval/success_rate": 0.5, "eval/mean_reward": 2.0}


@pytest.mark.slow
def test_a_real_run_writes_tensorboard_scalars(tmp_path: Path) -> None:
    pytest.importorskip("tensorboard", reason="the tensorboard extra is not installed")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    cfg = TrainConfig(
        scenario="merge", algo="v-ppo", seed=0, steps=40, num_envs=1, rollout_steps=20,
        batch_size=10, epochs=1, eval_every=20, eval_episodes=1, env_config={"duration": 4},
    )  # fmt: skip
    Trainer(cfg, tmp_path, progress=False).train()
    acc = EventAccumulator(str(tmp_path / "tb"))
    acc.Reload()
    tags = set(acc.Tags()["scalars"])
    for tag in ("rollout/ep_rew_mean", "train/value_loss", "train/approx_kl", "eval/success_rate"):
        assert tag in tags, tags
    evals = [json.loads(x) for x in (tmp_path / "log.jsonl").read_text().splitlines()]
    evals = [r for r in evals if r["type"] == "eval"]
    logged = [(e.step, e.value) for e in acc.Scalars("eval/success_rate")]
    assert logged == [(r["step"], pytest.approx(r["success_rate"])) for r in evals]
