"""Every service as a real process for the OpenAPI fuzz tests: ``telldrive serve NAME`` on a free
port, its data in a temporary directory, configured so that its state-changing endpoints are
cheap: a temporary SQLite memory db; a registry with two tiny models per scenario; a trainer
whose workers are the stand-in of tests/services/trainer/fake_worker.py (little CPU: it sleeps
10 ms per 10 steps and gives up after 60 s), one at a time, stopped at shutdown.

Fixtures are module-scoped and start what they need: ``-k memory`` starts the memory service
alone, the dashboard starts all five.
"""

from __future__ import annotations

import json
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from telldrive.testing import Service, spawn_service
from tests.services.student.helpers import make_checkpoint

ROOT = Path(__file__).resolve().parents[2]
FAKE_WORKER = ROOT / "tests" / "services" / "trainer" / "fake_worker.py"
TOKEN = "fuzz-token"
SCENARIOS = ("intersection", "merge", "highway")


def spawn(name: str, env: dict[str, str], directory: Path, timeout_s: float = 60.0) -> Service:
    """Start service ``name`` with ``env`` over the caller's environment; return once it serves
    its OpenAPI document (every service does, ready or not)."""
    return spawn_service(
        name, env, directory / f"{name}.log", ready_path="/openapi.json", timeout=timeout_s
    )


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("fuzz")


@pytest.fixture(scope="module")
def memory(data_dir: Path) -> Iterator[Service]:
    env = {
        "TELLDRIVE_API_TOKEN": TOKEN,
        "TELLDRIVE_MEMORY_DB_PATH": str(data_dir / "memory.sqlite3"),
    }
    service = spawn("memory", env, data_dir)
    yield service
    service.stop()


@pytest.fixture(scope="module")
def teacher(data_dir: Path, memory: Service) -> Iterator[Service]:
    """The rule backend, with the memory service: /reflect writes lessons and memories."""
    env = {
        "TELLDRIVE_API_TOKEN": TOKEN,
        "TELLDRIVE_TEACHER_MEMORY_URL": memory.url,
        "TELLDRIVE_TEACHER_MEMORY_TOKEN": TOKEN,
    }
    service = spawn("teacher", env, data_dir)
    yield service
    service.stop()


@pytest.fixture(scope="module")
def student(data_dir: Path) -> Iterator[Service]:
    """Two versions published per scenario: /decide has a model for each, and
    /models/rollback has a version to go back to."""
    from telldrive import registry

    reg = data_dir / "registry"
    for scenario in SCENARIOS:
        for seed in (0, 1):
            ckpt = make_checkpoint(data_dir / "ckpt" / f"{scenario}-{seed}", scenario, seed=seed)
            registry.publish(ckpt, reg, scenario)
    env = {"TELLDRIVE_API_TOKEN": TOKEN, "TELLDRIVE_STUDENT_REGISTRY": str(reg)}
    service = spawn("student", env, data_dir)
    yield service
    service.stop()


@pytest.fixture(scope="module")
def trainer(data_dir: Path) -> Iterator[Service]:
    """Runs are the fake worker's, one at a time; a temporary registry and runs dir."""
    env = {
        "TELLDRIVE_API_TOKEN": TOKEN,
        "TELLDRIVE_TRAINER_RUNS_DIR": str(data_dir / "runs"),
        "TELLDRIVE_TRAINER_REGISTRY": str(data_dir / "trainer-registry"),
        "TELLDRIVE_TRAINER_WORKER_COMMAND": json.dumps([sys.executable, str(FAKE_WORKER)]),
        "TELLDRIVE_TRAINER_POLL_S": "0.05",
        "TELLDRIVE_TRAINER_STOP_GRACE_S": "5",
    }
    service = spawn("trainer", env, data_dir)
    yield service
    service.stop()


@pytest.fixture(scope="module")
def dashboard(
    data_dir: Path, memory: Service, teacher: Service, student: Service, trainer: Service
) -> Iterator[Service]:
    env = {
        "TELLDRIVE_DASHBOARD_MEMORY_URL": memory.url,
        "TELLDRIVE_DASHBOARD_TEACHER_URL": teacher.url,
        "TELLDRIVE_DASHBOARD_STUDENT_URL": student.url,
        "TELLDRIVE_DASHBOARD_TRAINER_URL": trainer.url,
        "TELLDRIVE_DASHBOARD_RUNS_DIR": str(data_dir / "runs"),
        "TELLDRIVE_DASHBOARD_SCRAPE_INTERVAL_S": "0.2",
    }
    service = spawn("dashboard", env, data_dir)
    yield service
    service.stop()


@pytest.fixture(autouse=True)
def _node_id_for_schemathesis(request: pytest.FixtureRequest) -> None:
    """schemathesis 4.32's ``from_fixture`` reads and rewrites ``node._nodeid``, which pytest 9.2
    no longer has (it is ``node.nodeid``); an instance attribute of that name is all it needs."""
    if not hasattr(request.node, "_nodeid"):
        request.node._nodeid = request.node.nodeid
