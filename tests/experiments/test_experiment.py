"""`telldrive experiment`: config errors name the field; a tiny real grid runs end to end,
skips its finished cells when run again, and resumes interrupted cells from their checkpoints."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any, ClassVar

import pytest
import yaml
from typer.testing import CliRunner

from telldrive.cli import app
from telldrive.experiments import ExperimentConfigError, cells, load_config, parse_config
from telldrive.experiments.methods import Stop, run_ours, run_teacher
from telldrive.experiments.report import cell_dir
from telldrive.experiments.runner import plan
from telldrive.experiments.teachers import preflight
from telldrive.testing import free_port

BASE: dict[str, Any] = {
    "name": "t",
    "methods": ["v-ppo", "a2c", "teacher-only"],
    "scenarios": ["intersection"],
    "seeds": [0],
    "steps": 100,
}
LLM = {"backend": "openai", "model": "m"}
LOOP1 = {"teacher-only": {"loop_rounds": 1}}
LOOP_FIELD = "overrides.teacher-only.loop_rounds"
#: Short episodes: the grid tests spend their time in env steps.
FAST_ENV = {"duration": 6}


@pytest.mark.parametrize(
    "path", sorted((Path(__file__).parents[2] / "experiments").glob("*.yaml")), ids=lambda p: p.name
)
def test_shipped_configs_validate(path: Path) -> None:
    cfg = load_config(path)
    assert cells(cfg), path


@pytest.mark.parametrize(
    ("change", "field"),
    [
        ({"methods": ["ppo"]}, "methods[0]"),
        ({"scenarios": ["roundabout"]}, "scenarios[0]"),
        ({"stepz": 1}, "stepz"),
        ({"steps": 0}, "steps"),
        ({"seeds": []}, "seeds"),
        ({"seeds": [1, 1]}, "seeds"),
        ({"eval": {"episodes": 0}}, "eval.episodes"),
        ({"eval": {"episdes": 3}}, "eval.episdes"),
        ({"eval": {"heldout_episodes": -1}}, "eval.heldout_episodes"),
        ({"num_envs": 0}, "num_envs"),
        ({"num_envs": {"la-pop": 16}}, "num_envs.la-pop"),
        ({"num_envs": {"la-ppo": 17}}, "num_envs.la-ppo"),
        ({"num_envs": {"default": "x"}}, "num_envs.default"),
        ({"name": "../x"}, "name"),
        ({"overrides": {"a2c": {"lr": 1e-3}}}, "overrides.a2c.lr"),
        ({"overrides": {"dqnn": {}}}, "overrides.dqnn"),
        ({"overrides": {"v-ppo": {"steps": 5}}}, "overrides.v-ppo.steps"),
        ({"overrides": {"v-ppo": {"bogus": 0}}}, "overrides.v-ppo.bogus"),
        ({"overrides": {"v-ppo": {"batch_size": 0}}}, "overrides.v-ppo.batch_size"),
        # budgets no method can train on: one rollout, or DQN's warm-up, exceeds the steps
        ({"methods": ["recurrent-ppo"]}, "overrides.recurrent-ppo.n_steps"),
        ({"methods": ["dqn"]}, "overrides.dqn.learning_starts"),
        ({"overrides": {"a2c": {"n_steps": 101}}}, "overrides.a2c.n_steps"),
        ({"env_config": {"durationn": 3}}, "env_config.durationn"),
        ({"scenario_env_config": {"merge": {"duration": 3}}}, "scenario_env_config.merge"),
        ({"teacher": {"backend": "gpt"}}, "teacher.backend"),
        ({"teacher": {"backend": "openai", "model": "m"}}, "teacher.base_url"),
        ({"teacher": {**LLM, "base_url": "ftp://x"}}, "teacher.base_url"),
        (
            {"teacher": {**LLM, "base_url": "http://x", "prompt_version": "v9"}},
            "teacher.prompt_version",
        ),
        ({"teacher": {**LLM, "base_url": "http://x", "max_tokens": 4}}, "teacher.max_tokens"),
        # test episodes training saw: la-ppo reflects on its curve episodes
        ({"methods": ["la-ppo"], "eval": {"curve_seed": 10_095}}, "eval.curve_seed"),
        (
            {"methods": ["la-ppo"], "overrides": {"la-ppo": {"reflect_validation_seed": 10_050}}},
            "overrides.la-ppo.reflect_validation_seed",
        ),
        # the test seeds moved onto a default's seeds: the field the user set is eval.seed
        ({"methods": ["la-ppo"], "eval": {"seed": 20_000}}, "eval.seed"),
        # teacher-only's closed loop: the rule teacher's, on seeds the test never uses
        ({"overrides": {"teacher-only": {"loop_rounds": -1}}}, LOOP_FIELD),
        ({"teacher": {**LLM, "base_url": "http://x"}, "overrides": LOOP1}, LOOP_FIELD),
        ({"overrides": LOOP1, "eval": {"seed": 100_050}}, "eval.seed"),
        ({"overrides": LOOP1, "eval": {"seed": 199_950}}, "eval.seed"),
    ],
)
def test_config_errors_name_the_field(change: dict[str, Any], field: str) -> None:
    with pytest.raises(ExperimentConfigError) as info:
        parse_config({**BASE, **change})
    assert info.value.field == field
    assert str(info.value).startswith(f"{field}: ")


def test_valid_config_and_grid() -> None:
    cfg = parse_config({**BASE, "seeds": [0, 1], "overrides": {"a2c": {"n_steps": 10}}})
    grid = cells(cfg)
    # the rule teacher is deterministic: one teacher-only cell, not one per seed
    assert [c.key for c in grid] == [
        "intersection/v-ppo/seed0",
        "intersection/v-ppo/seed1",
        "intersection/a2c/seed0",
        "intersection/a2c/seed1",
        "intersection/teacher-only/seed0",
    ]
    assert grid[2].spec["params"]["n_steps"] == 10
    assert grid[2].spec["params"]["net_arch"] == [128, 128]
    assert grid[0].spec["train_config"]["hidden"] == 128
    # curve points run on the episodes after the test's 100, never on test episodes
    assert grid[0].spec["eval"]["seed"] == 10_000
    assert grid[0].spec["eval"]["curve_seed"] == grid[0].spec["train_config"]["eval_seed"] == 10_100


def test_env_counts_per_method() -> None:
    """`num_envs` as a mapping: each method's cells get their own count (our methods' trainer
    config, SB3's vec env and A2C's/RecurrentPPO's rollout length), the rest `default`."""
    methods = ["la-ppo", "v-ppo", "a2c", "recurrent-ppo", "teacher-only"]
    cfg = parse_config(
        {**BASE, "methods": methods, "steps": 3200, "num_envs": {"la-ppo": 16, "default": 2}}
    )
    grid = {c.method: c for c in cells(cfg)}
    assert grid["la-ppo"].spec["num_envs"] == grid["la-ppo"].spec["train_config"]["num_envs"] == 16
    assert grid["v-ppo"].spec["train_config"]["num_envs"] == 2
    assert grid["a2c"].spec["num_envs"] == 2
    assert grid["recurrent-ppo"].spec["params"]["n_steps"] == 800  # the 1600-step rollout / 2
    with pytest.raises(ExperimentConfigError) as info:
        parse_config({**BASE, "num_envs": {"la-pop": 16}})
    assert str(info.value).startswith("num_envs.la-pop: not a method; expected default or")
    with pytest.raises(ExperimentConfigError) as info:
        parse_config({**BASE, "overrides": {"v-ppo": {"num_envs": 16}}})
    assert info.value.field == "overrides.v-ppo.num_envs"
    assert "num_envs: {v-ppo: N}" in str(info.value)
    # a single count is every method's, as before
    plain = parse_config({**BASE, "num_envs": 4})
    assert {c.spec["num_envs"] for c in cells(plain)} == {4}


def _write(path: Path, data: dict[str, Any]) -> Path:
    """The YAML without a name: it defaults to the file's stem."""
    path.write_text(yaml.safe_dump({k: v for k, v in data.items() if k != "name"}))
    return path


@pytest.mark.parametrize(
    ("change", "field"),
    [
        ({"eval": {"episodes": 0}}, "eval.episodes"),
        ({"methods": ["v-ppo", "sac"]}, "methods[1]"),
        (
            {"teacher": {**LLM, "base_url": "http://127.0.0.1:{port}/v1"}},
            "teacher.base_url",
        ),
        (
            {
                "teacher": {
                    "backend": "openai",
                    "base_url": "http://127.0.0.1:{port}/v1",
                    "model": "m",
                    "api_key_env": "TELLDRIVE_TEST_NO_SUCH_KEY",
                }
            },
            "teacher.api_key_env",
        ),
    ],
)
def test_cli_rejects_before_running(change: dict[str, Any], field: str, tmp_path: Path) -> None:
    text = json.dumps(change).replace("{port}", str(free_port()))
    config = _write(tmp_path / "bad.yaml", {**BASE, **json.loads(text)})
    result = CliRunner().invoke(app, ["experiment", str(config), "--out", str(tmp_path / "r")])
    assert result.exit_code == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and f": {field}: " in lines[0], result.stderr
    assert not (tmp_path / "r").exists()  # nothing ran


def test_cells_recorded_before_an_optional_field_still_count(tmp_path: Path) -> None:
    """A finished cell whose recorded config lacks a field added since (None by default, as
    the teacher's prompt_version) is the same cell; a changed value is refused."""
    cfg = parse_config({**BASE, "methods": ["teacher-only"]})
    exp_dir, grid = plan(cfg, tmp_path)
    path = cell_dir(exp_dir, grid[0]) / "cell.json"
    path.parent.mkdir(parents=True)
    old = json.loads(json.dumps(grid[0].inputs))
    del old["teacher"]["prompt_version"], old["teacher"]["max_tokens"]
    path.write_text(json.dumps({"inputs": old}))
    assert plan(cfg, tmp_path)[1] == grid
    old["teacher"]["timeout_s"] = 5.0
    path.write_text(json.dumps({"inputs": old}))
    with pytest.raises(ExperimentConfigError, match=r"another config \(teacher.timeout_s: 5.0"):
        plan(cfg, tmp_path)


# -- the LLM teacher, against a fake OpenAI-compatible server -----------------------------------


class _FakeLLM(BaseHTTPRequestHandler):
    chats = 0
    bodies: ClassVar[list[dict[str, Any]]] = []

    def log_message(self, *args: Any) -> None:
        pass

    def _send(self, body: dict[str, Any]) -> None:
        data = json.dumps(body).encode()
        self.send_response(200)
        self.send_header("Content-Type", "application/json")
        self.send_header("Content-Length", str(len(data)))
        self.end_headers()
        self.wfile.write(data)

    def do_GET(self) -> None:
        self._send({"object": "list", "data": [{"id": "fake"}]})

    def do_POST(self) -> None:
        body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
        type(self).bodies.append(body)
        type(self).chats += 1
        reply = "Collision severity is low; keeping the speed is safe.\nDecision: slow_down"
        self._send({"choices": [{"message": {"role": "assistant", "content": reply}}]})


@pytest.fixture()
def fake_llm() -> Any:
    server = ThreadingHTTPServer(("127.0.0.1", 0), _FakeLLM)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    _FakeLLM.chats = 0
    _FakeLLM.bodies = []
    yield f"http://127.0.0.1:{server.server_address[1]}/v1"
    server.shutdown()


@pytest.mark.slow
def test_llm_teacher_acts_alone_and_guides_la_ppo(fake_llm: str, tmp_path: Path) -> None:
    cfg = parse_config(
        {
            **BASE,
            "methods": ["la-ppo", "teacher-only"],
            "seeds": [0, 1],
            "steps": 12,
            "eval": {"episodes": 1, "curve_episodes": 1, "every": 12},
            "env_config": {"duration": 4},
            "teacher": {"backend": "openai", "base_url": fake_llm, "model": "fake"},
            "overrides": {"la-ppo": {"rollout_steps": 12, "batch_size": 12, "epochs": 1}},
        }
    )
    preflight(cfg.teacher)
    grid = cells(cfg)
    # an LLM may answer differently each time: one teacher-only cell per seed
    assert [c.key for c in grid][-2:] == [
        "intersection/teacher-only/seed0",
        "intersection/teacher-only/seed1",
    ]
    alone = run_teacher(tmp_path / "t", grid[-1].spec, lambda s, p: None, Stop())
    assert alone["teacher"] == "fake" and alone["final"]["episodes"] == 1
    assert alone["teacher_stats"]["sources"].get("llm", 0) > 0
    # the fake always answers slow_down: every advice the model gave is one
    actions = alone["teacher_stats"]["actions"]
    assert actions.get("slow_down", 0) >= alone["teacher_stats"]["sources"]["llm"]
    assert sum(actions.values()) == sum(alone["teacher_stats"]["sources"].values())
    # the engine's defaults: the v1 prompt (its chain of thought) and 600 tokens
    assert {b["max_tokens"] for b in _FakeLLM.bodies} == {600}
    assert "step by step" in _FakeLLM.bodies[0]["messages"][0]["content"].lower()
    # the config's prompt version and reply length reach the LLM (the DiLu row's small model)
    small = {**grid[-1].spec["teacher"], "prompt_version": "small", "max_tokens": 24}
    _FakeLLM.bodies = []
    run_teacher(tmp_path / "t2", {**grid[-1].spec, "teacher": small}, lambda s, p: None, Stop())
    assert _FakeLLM.bodies and {b["max_tokens"] for b in _FakeLLM.bodies} == {24}
    system = _FakeLLM.bodies[0]["messages"][0]["content"]
    assert "Decision: <action>" in system and "step by step" not in system.lower()
    asked = _FakeLLM.chats
    assert asked >= alone["teacher_stats"]["sources"]["llm"]
    (tmp_path / "s").mkdir()
    guided = run_ours(tmp_path / "s", grid[0].spec, lambda s, p: None, Stop())
    assert guided["steps"] == 12 and guided["teacher"] == "fake"
    assert guided["teacher_stats"]["sources"].get("llm", 0) > 0
    assert _FakeLLM.chats > asked


def test_the_predictive_teacher_acts_alone_and_guides_la_ppo(tmp_path: Path) -> None:
    """Backend predictive: deterministic (one teacher-only cell), la-ppo's trainer asks it, and
    acting alone it models each test config (the test traffic, then the held-out one)."""
    cfg = parse_config(
        {
            **BASE,
            "methods": ["la-ppo", "teacher-only"],
            "seeds": [0, 1],
            "steps": 12,
            "eval": {"episodes": 1, "curve_episodes": 1, "every": 12, "heldout_episodes": 1},
            "env_config": {"duration": 4},
            "teacher": {"backend": "predictive"},
        }
    )
    grid = cells(cfg)
    assert [c.key for c in grid][-1:] == ["intersection/teacher-only/seed0"]
    assert grid[0].spec["train_config"]["teacher"] == "predictive"
    alone = run_teacher(tmp_path / "t", grid[-1].spec, lambda s, p: None, Stop())
    assert alone["teacher"] == "predictive" and alone["final"]["episodes"] == 1
    assert alone["heldout"]["episodes"] == 1
    for change, field in (
        (
            {"overrides": {"la-ppo": {"teacher": "rule"}}, "methods": ["la-ppo"]},
            "overrides.la-ppo.teacher",
        ),
        ({"overrides": LOOP1}, LOOP_FIELD),
    ):
        with pytest.raises(ExperimentConfigError) as info:
            parse_config({**BASE, **change, "teacher": {"backend": "predictive"}})
        assert info.value.field == field


# -- a tiny real grid through the CLI --------------------------------------------------------------


def _events(cell: Path) -> list[dict[str, Any]]:
    return [json.loads(x) for x in (cell / "events.jsonl").read_text().splitlines()]


@pytest.mark.slow
def test_grid_end_to_end_then_skips_finished_cells(tmp_path: Path) -> None:
    config = _write(
        tmp_path / "tiny.yaml",
        {
            **BASE,
            "methods": ["a2c", "teacher-only"],
            "seeds": [0, 1],
            "steps": 60,
            "eval": {"episodes": 2, "every": 30, "curve_episodes": 1},
            "env_config": FAST_ENV,
            "overrides": {"a2c": {"n_steps": 5}},
        },
    )
    out = tmp_path / "results"
    args = ["experiment", str(config), "--out", str(out), "--jobs", "2", "--no-progress"]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    exp = out / "tiny"
    for name in ("table.md", "table.csv", "curves-intersection.png", "teacher-vs-student.png"):
        assert (exp / name).stat().st_size > 0, name
    table = (exp / "table.md").read_text()
    assert "| intersection | A2C | 2 |" in table and "| Teacher only (rule) | 1 |" in table
    assert "Success Rate (%)" in table and "ΔTTCP (s)" in table
    rows = list(csv.DictReader((exp / "table.csv").open()))
    assert [(r["method"], r["seeds"]) for r in rows] == [("a2c", "2"), ("teacher-only", "1")]
    assert float(rows[0]["decision_ms_mean"]) > 0
    record = json.loads((exp / "experiment.json").read_text())
    assert record["config"]["steps"] == 60 and "a2c" in record["config_text"]
    for key in ("python", "torch", "highway-env", "stable-baselines3", "sb3-contrib"):
        assert record["versions"][key], key
    assert "git_commit" in record["versions"]
    assert set(record["cells"].values()) == {"finished"}
    cell = exp / "cells" / "intersection" / "a2c" / "seed1"
    res = json.loads((cell / "result.json").read_text())
    assert res["steps"] == 60 and [p["step"] for p in res["curve"]] == [30, 60]
    assert res["final"]["episodes"] == 2 and res["versions"]["sb3-contrib"] == "2.9.2"
    # each test keeps its episodes' outcomes; the held-out test ran on the held-out traffic
    for test in ("final", "heldout"):
        got = res[test]
        assert len(got["outcomes"]) == 2 and set(got["outcomes"]) <= set("sct")
        assert got["outcomes"].count("s") / 2 == got["success_rate"]
    spec = json.loads((cell / "cell.json").read_text())
    assert spec["heldout_config"]["traffic"]["abnormal_share"] == 0.3
    assert spec["heldout_config"]["duration"] == FAST_ENV["duration"]
    assert "Held-out Success (%)" in table and "## Success with 95% intervals" in table
    assert "| intersection | A2C | " in table and " (4), " in table  # 2 seeds x 2 episodes
    mtimes = {p: p.stat().st_mtime_ns for p in exp.glob("cells/*/*/*/result.json")}
    assert len(mtimes) == 3

    again = CliRunner().invoke(app, args)
    assert again.exit_code == 0, again.output
    assert "3 finished earlier (skipped), 0 to run" in again.stderr
    assert {p: p.stat().st_mtime_ns for p in mtimes} == mtimes
    for p in mtimes:  # no worker started again
        assert [e["event"] for e in _events(p.parent)] == ["start", "done"]

    # the same name with another budget would mix numbers: refused, nothing runs
    _write(config, {**yaml.safe_load(config.read_text()), "steps": 80})
    changed = CliRunner().invoke(app, args)
    assert changed.exit_code == 2
    assert "was run with another config (steps: 60 -> 80)" in changed.stderr


@pytest.mark.slow
def test_interrupted_cells_resume_from_their_checkpoints(tmp_path: Path) -> None:
    config = _write(
        tmp_path / "stop.yaml",
        {
            **BASE,
            "methods": ["v-ppo", "a2c"],
            "steps": 160,
            "eval": {"episodes": 1, "every": 20, "curve_episodes": 1},
            "env_config": FAST_ENV,
            "overrides": {
                "v-ppo": {"rollout_steps": 20, "batch_size": 20, "epochs": 1},
                "a2c": {"n_steps": 5},
            },
        },
    )
    out = tmp_path / "results"
    cmd = ["experiment", str(config), "--out", str(out), "--jobs", "2", "--no-progress"]
    cell = {m: out / "stop" / "cells" / "intersection" / m / "seed0" for m in ("v-ppo", "a2c")}
    checkpoints = [
        cell["v-ppo"] / "run" / "checkpoints" / "last" / "meta.json",
        cell["a2c"] / "sb3" / "LATEST",
    ]
    proc = subprocess.Popen(
        [sys.executable, "-m", "telldrive.cli", *cmd],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    try:
        # Each worker is stopped (as Ctrl-C or a SIGTERM to the grid would) right after its
        # first checkpoint, long before its budget: the grid then ends with the cells unfinished.
        pending = dict(zip(cell.values(), checkpoints, strict=True))
        deadline = time.monotonic() + 120
        while pending:
            assert proc.poll() is None and time.monotonic() < deadline, "no checkpoints"
            for c, ckpt in list(pending.items()):
                if ckpt.exists():
                    os.kill(_events(c)[0]["pid"], signal.SIGTERM)
                    del pending[c]
            time.sleep(0.1)
        output = proc.communicate(timeout=90)[0].decode()
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, output
    assert "interrupted intersection/v-ppo/seed0" in output
    for c in cell.values():
        assert not (c / "result.json").exists()
        assert [e["event"] for e in _events(c)] == ["start", "interrupted"]

    result = CliRunner().invoke(app, cmd)
    assert result.exit_code == 0, result.output
    for method, c in cell.items():
        res = json.loads((c / "result.json").read_text())
        assert res["steps"] == 160
        assert res["resumed_from"] and res["resumed_from"] > 0, method
        steps = [p["step"] for p in res["curve"]]
        assert steps == sorted(set(steps)) and steps[-1] == 160, (method, steps)
        events = _events(c)
        assert [e["event"] for e in events] == ["start", "interrupted", "start", "done"]
        # the cell's wall time counts both starts: the first up to its interruption
        first = events[1]["time"] - events[0]["time"]
        assert 0 < events[1]["wall_s"] <= first + 0.1
        assert res["wall_s_total"] == pytest.approx(events[1]["wall_s"] + res["wall_s"], abs=0.5)
    assert "resumed at step" in result.stderr and "s with the earlier starts)" in result.stderr


def test_a_cell_killed_outright_keeps_its_wall_time_to_its_last_progress(tmp_path: Path) -> None:
    from telldrive.experiments.worker import Progress

    (tmp_path / "progress.json").write_text(json.dumps({"step": 800, "wall_s": 120.5}))
    p = Progress(tmp_path, 1600)
    p.write()  # interrupted before its first report: the step stays where it was
    assert json.loads((tmp_path / "progress.json").read_text())["step"] == 800
    p(900, "train")
    got = json.loads((tmp_path / "progress.json").read_text())
    assert got["step"] == 900 and 120.5 <= got["wall_s"] < 125
    (tmp_path / "progress.json").write_text("{not json")  # a torn file: start from zero
    assert Progress(tmp_path, 1600).before == 0.0


@pytest.mark.slow
def test_an_sb3_cell_saved_before_the_ego_state_default_resumes_on_its_own_layout(
    tmp_path: Path,
) -> None:
    from stable_baselines3 import A2C

    from telldrive.driving import make_env
    from telldrive.experiments.methods import sb3_env_of

    spec = {"scenario": "intersection", "env_config": {"duration": 5}}
    for name, env_config in (("old", {"ego_state": False}), ("new", {})):
        (tmp_path / name).mkdir()
        model = A2C("MlpPolicy", make_env("intersection", env_config), device="cpu")
        model.save(tmp_path / name / "model.zip")
    old = sb3_env_of(spec, tmp_path / "old")
    assert old["env_config"] == {"duration": 5, "ego_state": False}
    assert make_env("intersection", old["env_config"]).observation_space.shape == (10, 7)
    assert sb3_env_of(spec, tmp_path / "new") == spec  # the default layout: nothing to add
    assert sb3_env_of(spec, None) == spec


def test_paired_differences_match_episode_for_episode() -> None:
    from telldrive.experiments.report import _pooled, paired_diff

    ours = [{"final": {"outcomes": "ssct"}}, {"final": {"outcomes": "sstt"}}]
    teacher = [{"final": {"outcomes": "scss"}}]  # one deterministic cell against each seed
    mean, (lo, hi), n = paired_diff(ours, teacher, "final", once=True)  # type: ignore[misc]
    # seed 0: 0, +1, -1, -1; seed 1: 0, +1, -1, -1
    assert n == 8 and mean == pytest.approx(-0.25) and lo < mean < hi
    # a method with only its seed 0 finished is paired with our seed 0 alone, not each seed
    seeded = [{**r, "seed": k} for k, r in enumerate(ours)]
    partial = [{"seed": 0, "final": {"outcomes": "scss"}}]
    mean, _, n = paired_diff(seeded, partial, "final")  # type: ignore[misc]
    assert n == 4 and mean == pytest.approx(-0.25)
    assert paired_diff(seeded, [{"seed": 2, "final": {"outcomes": "ssss"}}], "final") is None
    same = paired_diff(ours, ours, "final")
    assert same is not None and same[:2] == (0.0, (0.0, 0.0))
    assert paired_diff(ours, [{"final": {"success_rate": 1.0}}], "final") is None  # old cell
    pooled = _pooled(ours, "final")
    assert pooled is not None and pooled["n"] == 8 and pooled["success"] == 0.5
    assert pooled["crash"] == 0.125 and pooled["timeout"] == 0.375
    lo, hi = pooled["ci95"]
    assert lo < 0.5 < hi


def test_the_report_gives_intervals_held_out_drops_and_la_ppo_paired_differences() -> None:
    from telldrive.experiments.report import intervals_md

    cfg = parse_config(
        {
            **BASE,
            "methods": ["la-ppo", "v-ppo", "teacher-only"],
            "seeds": [0, 1],
            "eval": {"episodes": 4},
        }
    )
    plan = cells(cfg)
    got = {
        "la-ppo": ["ssss", "ssst"],
        "v-ppo": ["sccc", "scct"],
        "teacher-only": ["ssst"],
    }
    results = {
        c.key: {
            "final": {"outcomes": got[c.method][c.seed]},
            "heldout": {"outcomes": "sstt"},
        }
        for c in plan
    }
    md = intervals_md(cfg, plan, results)
    rows = {line.split(" | ")[1]: line for line in md.splitlines() if line.startswith("| ")}
    la, vp, teacher = rows["LA-PPO (ours)"], rows["V-PPO"], rows["Teacher only (rule)"]
    assert "87.5% [" in la and "(8), 0% / 12%" in la  # 7 of 8, pooled over 2 seeds
    assert "+37.5 points" in la  # 87.5% default, 50% held-out
    # la-ppo minus v-ppo: 5 of 8 episodes better, none worse
    assert "+62.5 [" in vp and "] above |" in vp
    # the teacher's one cell against each seed: +1 once, 0 elsewhere: not significant
    assert "+12.5 [" in teacher and "n.s." in teacher
    assert "+0.0 [+0.0, +0.0] n.s." in teacher  # held-out: the same outcomes


def test_the_report_gives_steps_to_70_and_90_and_la_ppo_against_v_ppo() -> None:
    from telldrive.experiments.report import speed_md, steps_to

    def curve(*rates: float) -> list[dict[str, Any]]:
        return [{"step": 1600 * (k + 1), "success_rate": r} for k, r in enumerate(rates)]

    # the mean of two seeds: 0.5, 0.7, 0.95 -> 70% at the second point, 90% at the third
    two = [curve(0.4, 0.6, 1.0), curve(0.6, 0.8, 0.9)]
    assert steps_to(two, 0.7) == 3200 and steps_to(two, 0.9) == 4800
    assert steps_to(two, 0.99) is None and steps_to([[]], 0.7) is None

    cfg = parse_config({**BASE, "methods": ["la-ppo", "v-ppo"], "seeds": [0, 1]})
    plan = cells(cfg)
    got = {"la-ppo": two, "v-ppo": [curve(0.2, 0.5, 0.6, 0.8)] * 2}
    results = {c.key: {"curve": got[c.method][c.seed]} for c in plan}
    md = speed_md(cfg, plan, results)
    assert "| intersection | LA-PPO (ours) | 2 | 3,200 | 4,800 |" in md
    assert "| V-PPO | 2 | 6,400 | not in 100 |" in md
    assert (
        "steps to 70% (target: at most half): met: la-ppo 3,200 against v-ppo 6,400 steps, 0.50x"
        in md
    )
    # v-ppo at 70% from its first point: the comparison moves to 90%, which it never reaches
    got["v-ppo"] = [curve(0.7, 0.8, 0.8, 0.8)] * 2
    results = {c.key: {"curve": got[c.method][c.seed]} for c in plan}
    assert "steps to 90% (target: at most half): met: v-ppo does not reach 90%" in speed_md(
        cfg, plan, results
    )
    got["la-ppo"] = [curve(0.1, 0.1)] * 2
    results = {c.key: {"curve": got[c.method][c.seed]} for c in plan}
    assert "not met: la-ppo does not reach 90%" in speed_md(cfg, plan, results)


def test_the_report_gives_each_cells_wall_time_and_the_grids() -> None:
    from telldrive.experiments.report import wall_md

    cfg = parse_config({**BASE, "methods": ["la-ppo", "dqn"], "seeds": [0, 1], "steps": 1000})
    plan = cells(cfg)
    walls = {
        ("la-ppo", 0): {"wall_s": 10.0, "wall_s_total": 900.0},
        ("la-ppo", 1): {"wall_s": 700.0},
    }
    # a cell resumed before wall_s_total existed counts its last start only: marked
    walls[("dqn", 0)] = {"wall_s": 56.0, "resumed_from": 97_500}
    results = {c.key: walls[c.method, c.seed] for c in plan if (c.method, c.seed) in walls}
    md = wall_md(cfg, plan, results)
    assert "| intersection | LA-PPO (ours) | 2 | 800 (700-900) | 1,600 |" in md
    assert "| DQN | 1 | 56 (56-56)* | 56* |" in md
    assert "In all: 1,656 s over 3 finished cells (0.5 h of cell time)." in md
    assert "Simulation: `batched`" in md
