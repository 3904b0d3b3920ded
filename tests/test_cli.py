"""The telldrive command: bad input gets one line and a non-zero exit; eval prints numbers."""

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from telldrive.cli import app

runner = CliRunner()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["eval", "--policy", "genius"], "--policy: unknown policy 'genius'"),
        (["eval", "--episodes", "-3"], "--episodes must be >= 1"),
        (["eval", "--scenario", "moon"], "--scenario: unknown scenario 'moon'"),
        (["eval", "--env-config", "/nonexistent.json"], "cannot read env config"),
        (["serve", "nonsense"], "unknown service 'nonsense'"),
        (["scene", "--scenario", "all"], "--scenario: scene takes one scenario"),
        (["scene", "--scenario", "merge,highway"], "run one scene per scenario"),
        (["eval", "--checkpoint", "/nonexistent/model.safetensors"], "--checkpoint: no checkpoint"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(args: list[str], message: str) -> None:
    result = runner.invoke(app, args)
    assert result.exit_code == 2
    out = result.output.strip()
    assert message in out
    assert "Traceback" not in out
    assert len(out.splitlines()) == 1


def test_bad_env_config_key_is_named(tmp_path: Path) -> None:
    f = tmp_path / "env.json"
    f.write_text(json.dumps({"vehicles_count": 5, "colour": "red"}))
    result = runner.invoke(app, ["eval", "--scenario", "highway", "--env-config", str(f)])
    assert result.exit_code == 2
    assert "unknown config key 'colour'" in result.output


def test_malformed_json_is_rejected(tmp_path: Path) -> None:
    f = tmp_path / "env.json"
    f.write_text("{not json")
    result = runner.invoke(app, ["eval", "--env-config", str(f)])
    assert result.exit_code == 2 and "not valid JSON" in result.output


def test_eval_json_reports_the_metrics(tmp_path: Path) -> None:
    f = tmp_path / "env.json"
    f.write_text(json.dumps({"duration": 3}))
    result = runner.invoke(
        app,
        [
            "eval",
            "--policy",
            "rule",
            "--scenario",
            "highway",
            "--episodes",
            "1",
            "--json",
            "--env-config",
            str(f),
            "--no-progress",
        ],
    )
    assert result.exit_code == 0, result.output
    (row,) = json.loads(result.output)
    assert row["scenario"] == "highway" and row["episodes"] == 1
    # the same episode (seed 0) driven by the same rule teacher through the library
    from telldrive.evaluation import make_chooser, run_episodes

    chooser, _ = make_chooser("rule", 0)
    (episode,) = run_episodes("highway", chooser, 1, 0, {"duration": 3})
    assert row["success_rate"] == float(episode.success)
    assert row["mean_return"] == pytest.approx(episode.episode_return)
    assert row["mean_speed"] > 0 and row["decision_ms"] > 0


def test_help_explains_itself() -> None:
    result = runner.invoke(app, ["--help"])
    assert result.exit_code == 0
    assert "intersection" in result.output and "eval" in result.output


def test_a_bad_checkpoint_fails_before_any_progress_bar(tmp_path: Path) -> None:
    (tmp_path / "model.safetensors").write_bytes(b"not weights")
    result = runner.invoke(app, ["eval", "--checkpoint", str(tmp_path / "model.safetensors")])
    assert result.exit_code == 2
    assert result.output.startswith("error: --checkpoint: ") and "ep/s" not in result.output


def test_decisions_are_timed_on_one_torch_thread() -> None:
    """Regression: `eval --checkpoint` timed the student with torch's default threads, about
    100x slower on a busy machine than the student service's one thread."""
    import torch

    from telldrive.evaluation import DECISION_THREADS, run_episodes

    seen: list[int] = []

    def choose(env: object, scene: object, obs: object) -> int:
        seen.append(torch.get_num_threads())
        return 1

    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        list(run_episodes("intersection", choose, 1, 0, {"duration": 3}))
        assert set(seen) == {DECISION_THREADS}
        assert torch.get_num_threads() == 2  # restored
    finally:
        torch.set_num_threads(before)


def test_the_eval_table_says_how_decisions_were_timed() -> None:
    result = runner.invoke(app, ["eval", "--policy", "random", "--episodes", "1", "--no-progress"])
    assert result.exit_code == 0, result.output
    assert "Decision ms: time per decision: wall clock" in result.output
    assert "1 torch thread" in result.output
