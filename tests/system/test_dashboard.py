"""The dashboard in a real browser: headless Debian chromium (selenium + chromedriver) against
real memory, teacher (its LLM unreachable) and student processes and a local training run.

- the page loads with no console error;
- the health table shows each service's state from its probes: memory and student up, the
  teacher not ready (its LLM endpoint does not answer), the absent trainer down;
- every chart has data points: training curves from log.jsonl, live charts from /metrics.

Set TELLDRIVE_DASHBOARD_SCREENSHOT=docs/dashboard.png to keep the screenshot of the whole stack
after a real run (docs/dashboard.md).
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import subprocess
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from telldrive import registry
from telldrive.testing import free_port, spawn_service
from tests.services.student.helpers import example_observation, make_checkpoint
from tests.services.teacher.helpers import load_scene

ROOT = Path(__file__).resolve().parents[2]
CHROMIUM = Path("/usr/bin/chromium")
CHROMEDRIVER = Path("/usr/bin/chromedriver")
OBS = example_observation()
CHARTS = [
    "chart-return",
    "chart-success",
    "chart-kl",
    "chart-coverage",
    "chart-decide-rate",
    "chart-decide-latency",
    "chart-teacher-latency",
    "chart-fallbacks",
    "chart-memory",
]

webdriver = pytest.importorskip("selenium.webdriver", reason="selenium is not installed")
if not CHROMIUM.exists() or not CHROMEDRIVER.exists():
    pytest.skip(
        "needs Debian's chromium and chromium-driver (/usr/bin/chromium, /usr/bin/chromedriver)",
        allow_module_level=True,
    )


def _serve(name: str, env: dict[str, str], log: Path) -> tuple[subprocess.Popen[bytes], str]:
    service = spawn_service(name, env, log)
    return service.proc, service.url


def _stop_all(procs: list[subprocess.Popen[bytes]], timeout_s: float) -> None:
    """SIGTERM to every process first (they stop side by side), then SIGKILL to each one still
    there after ``timeout_s``."""
    for p in procs:
        p.terminate()
    for p in procs:
        try:
            p.wait(timeout_s)
        except subprocess.TimeoutExpired:
            p.kill()


def _training_run(root: Path) -> None:
    run = root / "intersection" / "la-ppo" / "seed0"
    run.mkdir(parents=True)
    with (run / "log.jsonl").open("w") as f:
        for i in range(1, 21):
            step = 1600 * i
            f.write(
                json.dumps(
                    {"type": "train", "step": step, "ep_return": 1.5 + 0.2 * i,
                     "ep_success": min(0.3 + 0.03 * i, 1.0), "kl_to_teacher": 0.8 / i,
                     "teacher_coverage": max(1.0 - 0.05 * i, 0.0),
                     "lagrange_multiplier": 1.0 + 0.01 * i}
                ) + "\n"
            )  # fmt: skip
            if i % 5 == 0:
                f.write(
                    json.dumps(
                        {"type": "eval", "step": step, "success_rate": 0.2 + 0.035 * i,
                         "mean_return": 2.0 + 0.25 * i, "mean_speed": 8.5}
                    ) + "\n"
                )  # fmt: skip


@pytest.fixture
def stack(tmp_path: Path) -> Iterator[dict[str, Any]]:
    procs: list[subprocess.Popen[bytes]] = []
    stop = threading.Event()
    threads: list[threading.Thread] = []
    try:
        reg = tmp_path / "registry"
        ckpt = make_checkpoint(tmp_path / "ckpt", "intersection", seed=1)
        registry.publish(ckpt, reg, "intersection")
        memory, memory_url = _serve(
            "memory", {"TELLDRIVE_MEMORY_DB_PATH": str(tmp_path / "m.sqlite3")}, tmp_path / "m.log"
        )
        procs.append(memory)
        # an LLM backend nobody answers: every advice falls back to the rule teacher, by cause
        teacher_env = {
            "TELLDRIVE_TEACHER_BACKEND": "openai",
            "TELLDRIVE_TEACHER_OPENAI_BASE_URL": f"http://127.0.0.1:{free_port()}/v1",
            "TELLDRIVE_TEACHER_OPENAI_API_KEY": "unused",
            "TELLDRIVE_TEACHER_MAX_RETRIES": "0",
            "TELLDRIVE_TEACHER_TIMEOUT_S": "1",
        }
        teacher, teacher_url = _serve("teacher", teacher_env, tmp_path / "t.log")
        procs.append(teacher)
        student, student_url = _serve(
            "student", {"TELLDRIVE_STUDENT_REGISTRY": str(reg)}, tmp_path / "s.log"
        )
        procs.append(student)
        _training_run(tmp_path / "runs")
        dashboard, dashboard_url = _serve(
            "dashboard",
            {
                "TELLDRIVE_DASHBOARD_MEMORY_URL": memory_url,
                "TELLDRIVE_DASHBOARD_TEACHER_URL": teacher_url,
                "TELLDRIVE_DASHBOARD_STUDENT_URL": student_url,
                "TELLDRIVE_DASHBOARD_TRAINER_URL": f"http://127.0.0.1:{free_port()}",  # absent
                "TELLDRIVE_DASHBOARD_RUNS_DIR": str(tmp_path / "runs"),
                "TELLDRIVE_DASHBOARD_SCRAPE_INTERVAL_S": "0.5",
                "TELLDRIVE_DASHBOARD_POLL_MS": "500",
            },
            tmp_path / "d.log",
        )
        procs.append(dashboard)

        z = [0.01 * i for i in range(29)]
        for action in ("slow_down", "cruise"):
            body = {"scenario": "intersection", "z": z, "scene_text": "t", "action": action}
            assert httpx.post(memory_url + "/memories", json=body).status_code == 201
            z = z[::-1]
        scene = load_scene("intersection").model_dump(mode="json")

        def load(call: Callable[[httpx.Client], httpx.Response], url: str) -> None:
            with httpx.Client(base_url=url, timeout=10) as http:
                while not stop.is_set():
                    assert call(http).status_code == 200
                    time.sleep(0.01)

        for call, url in (
            (lambda h: h.post("/decide", json={"scenario": "intersection", "observation": OBS}),
             student_url),
            (lambda h: h.post("/advise", json={"scene": scene}), teacher_url),
            (lambda h: h.post("/memories/search", json={"scenario": "intersection", "z": z}),
             memory_url),
        ):  # fmt: skip
            threads.append(threading.Thread(target=load, args=(call, url), daemon=True))
            threads[-1].start()
        yield {"url": dashboard_url, "tmp": tmp_path}
    finally:
        stop.set()
        for t in threads:
            t.join(10)
        _stop_all(procs, timeout_s=10)


def _browser(profile: Path) -> Any:
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = str(CHROMIUM)
    for flag in (
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--no-first-run",
        "--disable-dev-shm-usage",
        f"--user-data-dir={profile}",
        "--window-size=1400,1500",
    ):
        options.add_argument(flag)
    options.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    return webdriver.Chrome(options=options, service=Service(str(CHROMEDRIVER)))


@contextlib.contextmanager
def browser(profile: Path) -> Iterator[Any]:
    """A headless chromium session, quit however the block ends; a block that ends well also
    asserts that the page logged no console error."""
    driver = _browser(profile)
    try:
        yield driver
        logs = driver.get_log("browser")
    finally:
        driver.quit()
    errors = [e for e in logs if e["level"] in ("SEVERE", "ERROR")]
    assert errors == [], errors


VIDEO_JS = """
const fig = document.querySelector(`#videos figure[data-run="${arguments[0]}"]`);
if (!fig) return null;
const v = fig.querySelector("video");
let brightness = null;  // mean red of the picture above the caption: the grey road, not black
if (v.videoWidth) {
  const c = document.createElement("canvas");
  c.width = v.videoWidth; c.height = v.videoHeight;
  const g = c.getContext("2d");
  g.drawImage(v, 0, 0);
  const px = g.getImageData(0, 0, c.width, Math.floor(c.height / 2)).data;
  let sum = 0;
  for (let i = 0; i < px.length; i += 4) sum += px[i];
  brightness = sum / (px.length / 4);
}
return {src: v.currentSrc, ready: v.readyState, time: v.currentTime, width: v.videoWidth,
        error: v.error && v.error.message, caption: fig.querySelector("figcaption").textContent,
        brightness};
"""

POINTS_JS = """
const out = {};
for (const chart of Object.values(Chart.instances)) {
  out[chart.canvas.id] = chart.data.datasets.map(
    (d) => d.data.filter((p) => p !== null && (typeof p !== "object" || p.y !== null)).length);
}
return out;
"""


STATUS_JS = """
const out = {};
for (const row of document.querySelectorAll("#health tbody tr")) {
  out[row.dataset.service] = row.querySelector(".status").textContent;
}
return out;
"""


def test_dashboard_shows_live_data_without_console_errors(stack: dict[str, Any]) -> None:
    with browser(stack["tmp"] / "chromium-profile") as driver:
        driver.get(stack["url"] + "/")
        deadline = time.monotonic() + 30
        while True:
            points = driver.execute_script(POINTS_JS)
            status = driver.execute_script(STATUS_JS)  # one script: the table is redrawn
            ready = (
                sorted(points) == sorted(CHARTS)
                and all(any(n > 0 for n in sets) for sets in points.values())
                and all(n >= 3 for n in points["chart-decide-latency"])
            )
            if ready and status.get("student") == "up" and status.get("teacher") == "not ready":
                break
            assert time.monotonic() < deadline, (points, status)
            time.sleep(0.25)
        expected = {"memory": "up", "teacher": "not ready", "student": "up", "trainer": "down"}
        assert status == expected
        teacher_note = driver.find_element(
            "css selector", '#health tr[data-service="teacher"] td:last-child'
        ).text
        assert "failing" in teacher_note and "connection" in teacher_note, teacher_note
        assert all(n >= 3 for n in points["chart-memory"])  # one line per scenario
        assert len(points["chart-return"]) == 2  # the train curve and the eval curve
        note = driver.find_element("css selector", "#training-note").text
        assert "training runs: 1" in note and "local: ok" in note
        shot = stack["tmp"] / "dashboard.png"
        driver.save_screenshot(str(shot))
        assert shot.stat().st_size > 10_000


SERIES_JS = """
const out = {};
for (const chart of Object.values(Chart.instances)) {
  out[chart.canvas.id] = Object.fromEntries(chart.data.datasets.map(
    (d) => [d.label, d.data.filter((p) => p && p.y !== null).map((p) => [p.x, p.y])]));
}
return out;
"""


def test_dashboard_shows_a_run_of_the_trainer_service(tmp_path: Path) -> None:
    """A real tiny run through the trainer service; the page draws that run's own numbers."""
    procs: list[subprocess.Popen[bytes]] = []
    try:
        trainer, trainer_url = _serve(
            "trainer",
            {
                "TELLDRIVE_TRAINER_RUNS_DIR": str(tmp_path / "runs"),
                "TELLDRIVE_TRAINER_POLL_S": "0.2",
            },
            tmp_path / "trainer.log",
        )
        procs.append(trainer)
        body = {
            "scenario": "intersection", "algo": "la-ppo", "teacher": "rule", "steps": 60,
            "rollout_steps": 30, "batch_size": 16, "epochs": 1, "eval_every": 30,
            "eval_episodes": 1, "num_envs": 1,
        }  # fmt: skip
        run_id = httpx.post(f"{trainer_url}/runs", json=body).json()["id"]
        deadline = time.monotonic() + 180
        while (run := httpx.get(f"{trainer_url}/runs/{run_id}").json())["status"] in (
            "queued",
            "running",
        ):
            assert time.monotonic() < deadline, run
            time.sleep(0.5)
        assert run["status"] == "finished", run
        log = [json.loads(x) for x in (Path(run["out"]) / "log.jsonl").read_text().splitlines()]
        train = [r for r in log if r["type"] == "train"]
        evals = [r for r in log if r["type"] == "eval"]
        assert len(train) == 2 and len(evals) == 2
        dashboard, dashboard_url = _serve(
            "dashboard",
            {
                "TELLDRIVE_DASHBOARD_MEMORY_URL": "",
                "TELLDRIVE_DASHBOARD_TEACHER_URL": "",
                "TELLDRIVE_DASHBOARD_STUDENT_URL": "",
                "TELLDRIVE_DASHBOARD_TRAINER_URL": trainer_url,  # the trainer service only
                "TELLDRIVE_DASHBOARD_SCRAPE_INTERVAL_S": "0.5",
                "TELLDRIVE_DASHBOARD_POLL_MS": "500",
            },
            tmp_path / "d.log",
        )
        procs.append(dashboard)
        with browser(tmp_path / "chromium-profile") as driver:
            driver.get(dashboard_url + "/")
            deadline = time.monotonic() + 30
            while True:
                series = driver.execute_script(SERIES_JS)
                status = driver.execute_script(STATUS_JS)
                if f"{run_id} (eval)" in series.get("chart-success", {}) and status.get("trainer"):
                    break
                assert time.monotonic() < deadline, (series, status)
                time.sleep(0.25)
            assert status == {"trainer": "up"}
            success, ret = series["chart-success"], series["chart-return"]
            assert success[f"{run_id} (eval)"] == [[r["step"], r["success_rate"]] for r in evals]
            assert ret[f"{run_id} (eval)"] == [[r["step"], r["mean_return"]] for r in evals]
            expected = [[r["step"], r["ep_return"]] for r in train if r["ep_return"] is not None]
            assert ret.get(run_id, []) == expected
            coverage = series["chart-coverage"][run_id]
            assert coverage == [[r["step"], r["teacher_coverage"]] for r in train]
            # the rule teacher labelled every state of the first rollout
            assert coverage[0][1] == 1.0
            note = driver.find_element("css selector", "#training-note").text
            assert "training runs: 1" in note and "trainer: ok" in note
            # The run's newest best checkpoint was recorded (the trainer service's default), and
            # the page plays it: the dashboard proxies the MP4 from the trainer service.
            videos = httpx.get(f"{trainer_url}/runs/{run_id}/videos").json()
            assert videos, "the trainer service recorded no video"
            deadline = time.monotonic() + 30
            while True:
                state = driver.execute_script(VIDEO_JS, run_id)
                if state and state["time"] > 0.2:
                    break
                assert time.monotonic() < deadline, state
                time.sleep(0.25)
            assert state["error"] is None and state["width"] > 0 and state["ready"] >= 2
            assert state["brightness"] > 50, state  # frames of the road, not black
            assert state["src"].endswith(f"/api/videos/{run_id}/{videos[0]['name']}")
            assert (
                "intersection" in state["caption"]
                and f"step {videos[0]['step']}" in state["caption"]
            )
            gone = httpx.get(f"{dashboard_url}/api/videos/{run_id}/nope.mp4")
            assert gone.status_code == 404 and "has no video" in gone.json()["message"]
    finally:
        _stop_all(procs, timeout_s=30)


LABELS_JS = """
const out = {};
for (const chart of Object.values(Chart.instances)) {
  out[chart.canvas.id] = chart.data.datasets.map((d) => d.label);
}
return out;
"""


def test_dashboard_of_telldrive_up_after_a_real_run(tmp_path: Path) -> None:
    """The whole stack as an operator runs it: `telldrive up`, one short merge run through the
    trainer service with the remote teacher (its queue workers answer), five /decide calls.
    The page shows the run once, the workers' advice and latency, the run's video playing, and
    no console error. TELLDRIVE_DASHBOARD_SCREENSHOT=docs/dashboard.png keeps the picture."""
    from telldrive.driving import make_env
    from tests.system.test_up import AUTH, running_up, wait_for

    if shutil.which("redis-server") is None:
        pytest.skip("redis-server is not installed")
    from telldrive.bundled import bundled_students

    with running_up(tmp_path / "data", tmp_path / "up.log", students=True) as up:
        # a fresh stack serves the bundled students at once (seeded into the empty registry)
        bundled = bundled_students()
        assert bundled, "no bundled student in telldrive/students"
        for scenario in bundled:
            obs, _ = make_env(scenario).reset(seed=0)
            r = httpx.post(
                f"{up.urls['student']}/decide",
                json={"scenario": scenario, "observation": obs.tolist()},
            )
            assert r.status_code == 200 and r.json()["model_version"] == 1, r.text
            assert f"registry: seeded {scenario}: bundled la-ppo student" in up.log.read_text()
        trainer = up.urls["trainer"]
        body = {
            "scenario": "merge", "algo": "la-ppo", "teacher": "remote", "steps": 400,
            "rollout_steps": 200, "batch_size": 50, "epochs": 2, "eval_every": 200,
            "eval_episodes": 2, "num_envs": 1,
        }  # fmt: skip
        run_id = httpx.post(f"{trainer}/runs", json=body, headers=AUTH).json()["id"]

        def finished() -> dict[str, Any] | None:
            run: dict[str, Any] = httpx.get(f"{trainer}/runs/{run_id}").json()
            return run if run["status"] not in ("queued", "running") else None

        run = wait_for(finished, 240, "the training run")
        assert run["status"] == "finished", run
        obs, _ = make_env("merge").reset(seed=0)
        for _ in range(5):
            r = httpx.post(
                f"{up.urls['student']}/decide",
                json={"scenario": "merge", "observation": obs.tolist()},
            )
            assert r.status_code == 200, r.text
        with browser(tmp_path / "chromium-profile") as driver:
            driver.get(up.urls["dashboard"] + "/")
            deadline = time.monotonic() + 60
            while True:
                labels = driver.execute_script(LABELS_JS)
                stats = driver.find_element("css selector", "#stats").text
                video = driver.execute_script(VIDEO_JS, run_id)
                ready = (
                    f"{run_id} (eval)" in labels.get("chart-success", [])
                    and "teacher advice (all processes)" in stats
                    and video is not None
                    and video["time"] > 0.2
                )
                if ready:
                    break
                assert time.monotonic() < deadline, (labels, stats, video)
                time.sleep(0.5)
            assert video["brightness"] > 50, video  # frames of the road, not black
            for chart, names in labels.items():  # each run once in every legend
                assert len(names) == len(set(names)), (chart, names)
            note = driver.find_element("css selector", "#training-note").text
            assert "training runs: 1" in note, note
            advice = int(stats.split("teacher advice (all processes): ")[1].split()[0])
            assert advice >= 200, stats  # the guided rollout's states, answered by the workers
            teacher_latency = driver.execute_script(POINTS_JS)["chart-teacher-latency"]
            assert any(n > 0 for n in teacher_latency), teacher_latency
            target = os.environ.get("TELLDRIVE_DASHBOARD_SCREENSHOT")
            shot = tmp_path / "dashboard.png"
            driver.save_screenshot(str(shot))
            if target:
                shutil.copyfile(shot, ROOT / target)
