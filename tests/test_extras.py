"""Optional dependencies by use: services and training run on the core alone, and a command
that needs a missing extra names it (one line, no traceback)."""

from __future__ import annotations

import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from telldrive.cli import app
from telldrive.extras import EXTRAS

ROOT = Path(__file__).resolve().parents[1]
#: the modules a core install may lack. matplotlib is not one: highway-env (core) requires it
#: and imports it, so the `plots` extra only matters to an install without highway-env's deps
OPTIONAL = list(EXTRAS["baselines"])


def test_the_core_leaves_the_extras_out() -> None:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    core = " ".join(project["dependencies"])
    for dist in ("stable-baselines3", "sb3-contrib", "matplotlib"):
        assert dist not in core
    extras = project["optional-dependencies"]
    assert {"stable-baselines3==2.9.2", "sb3-contrib==2.9.2"} <= set(extras["baselines"])
    assert any(d.startswith("matplotlib") for d in extras["plots"])


#: in a fresh interpreter where the optional modules cannot be imported: every service's app
#: is built, the teacher worker and the trainer imported, and a tiny training run made
BLOCKED_RUN = """
import sys
for name in {optional!r}:
    sys.modules[name] = None  # `import name` now raises ImportError
from services.dashboard.app import create_app as dashboard
from services.memory.app import create_app as memory
from services.student.app import create_app as student
from services.teacher.app import create_app as teacher
from services.trainer.app import create_app as trainer
import services.teacher.worker
from telldrive.rl.config import TrainConfig
from pathlib import Path
from telldrive.rl.trainer import Trainer
for factory in (dashboard, memory, student, teacher, trainer):
    factory()
cfg = TrainConfig(scenario="merge", algo="la-ppo", steps=64, num_envs=1, rollout_steps=32,
                  batch_size=16, epochs=1, eval_episodes=1, seed=0)
Trainer(cfg, Path(sys.argv[1]), progress=False).train()
print("ok")
"""


def test_services_and_training_run_without_the_extras(tmp_path: Path) -> None:
    out = subprocess.run(
        [sys.executable, "-c", BLOCKED_RUN.format(optional=OPTIONAL), str(tmp_path / "run")],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.strip().endswith("ok")


@pytest.fixture
def without(monkeypatch: pytest.MonkeyPatch):  # type: ignore[no-untyped-def]
    def block(*modules: str) -> None:
        for name in modules:
            monkeypatch.setitem(sys.modules, name, None)

    return block


def test_plot_names_the_plots_extra(without, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    run = tmp_path / "run"
    run.mkdir()
    (run / "log.jsonl").write_text('{"type": "eval", "step": 10, "success_rate": 0.5}\n')
    without("matplotlib")
    result = CliRunner().invoke(app, ["plot", str(run), "--out", str(tmp_path / "c.png")])
    assert result.exit_code == 2
    assert "pip install 'telldrive[plots]'" in result.output
    assert "Traceback" not in result.output
    assert not (tmp_path / "c.png").exists()


@pytest.mark.parametrize(
    ("blocked", "methods", "extra"),
    [
        (("stable_baselines3",), ["v-ppo", "a2c"], "baselines"),
        (("sb3_contrib",), ["recurrent-ppo"], "baselines"),
        (("matplotlib",), ["v-ppo"], "plots"),
    ],
)
def test_experiment_names_the_extra_before_any_cell_runs(  # type: ignore[no-untyped-def]
    without, tmp_path: Path, blocked: tuple[str, ...], methods: list[str], extra: str
) -> None:
    config = tmp_path / "grid.yaml"
    config.write_text(
        yaml.safe_dump({"methods": methods, "scenarios": ["merge"], "seeds": [0], "steps": 2000})
    )
    without(*blocked)
    out = tmp_path / "results"
    result = CliRunner().invoke(app, ["experiment", str(config), "--out", str(out)])
    assert result.exit_code == 2, result.output
    assert f"pip install 'telldrive[{extra}]'" in result.output
    assert blocked[0] in result.output
    assert "Traceback" not in result.output
    assert not (out / "grid").exists()


def test_experiment_without_baselines_still_runs_our_methods(without, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    """The check is by use: a grid with no SB3 method passes it with SB3 missing."""
    config = tmp_path / "ours.yaml"
    config.write_text(
        yaml.safe_dump({"methods": ["v-ppo"], "scenarios": ["merge"], "seeds": [0], "steps": 100})
    )
    without("stable_baselines3", "sb3_contrib")
    result = CliRunner().invoke(app, ["experiment", str(config), "--check"])
    assert result.exit_code == 0, result.output
    assert "1 cells" in result.output
