"""docker-compose.yml is valid (``docker-compose config``) and runs each service with the same
command ``telldrive up`` runs (telldrive/cli/up.py is the one source of truth)."""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path
from typing import Any

import pytest
import yaml

from telldrive.cli.up import (
    DEFAULT_PORTS,
    PROBES,
    SERVICES,
    TEACHER_WORKERS,
    WORKER,
    serve_args,
    worker_args,
)

ROOT = Path(__file__).resolve().parents[2]
COMPOSE = shutil.which("docker-compose") or (
    "/usr/bin/docker-compose" if Path("/usr/bin/docker-compose").exists() else None
)

pytestmark = pytest.mark.skipif(
    COMPOSE is None,
    reason="docker-compose is not installed (Debian: apt-get install docker-compose)",
)


def compose_config(*args: str) -> dict[str, Any]:
    """``docker-compose config`` of the project's file (``args``: e.g. a profile), parsed."""
    assert COMPOSE is not None
    env = {
        k: v
        for k, v in os.environ.items()
        if not k.startswith(("COMPOSE_", "DOCKER_", "TELLDRIVE_TRAIN", "TELLDRIVE_RAY"))
    }
    r = subprocess.run(
        [COMPOSE, "-f", str(ROOT / "docker-compose.yml"), *args, "config"],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 0, r.stderr
    data: dict[str, Any] = yaml.safe_load(r.stdout)
    return data


@pytest.fixture(scope="module")
def config() -> dict[str, Any]:
    return compose_config()


def test_every_service_runs_the_command_telldrive_up_runs(config: dict[str, Any]) -> None:
    services = config["services"]
    assert set(SERVICES) | {"redis"} <= set(services)
    for name in SERVICES:
        expected = ["telldrive", *serve_args(name, "0.0.0.0", DEFAULT_PORTS[name])]
        assert services[name]["command"] == expected, name
    assert services[WORKER]["command"] == ["telldrive", *worker_args()]


def test_healthchecks_and_dependencies(config: dict[str, Any]) -> None:
    services = config["services"]
    for name in (*SERVICES, "redis"):
        test = services[name]["healthcheck"]["test"]
        assert test[0] == "CMD"
        if name != "redis":
            command = " ".join(test)
            assert f"'127.0.0.1', {DEFAULT_PORTS[name]}" in command, name
            # the probe `telldrive up` waits on, and only a 200 is healthy
            assert f"c.request('GET', '{PROBES[name]}')" in command, name
            assert "status != 200" in command, name
    # readiness where a dependent waits for it; liveness for the student (it serves without a
    # model) and the teacher (it advises, by its fallback, while its LLM endpoint fails)
    assert PROBES["memory"] == PROBES["trainer"] == "/readyz"
    assert PROBES["student"] == PROBES["teacher"] == "/healthz"
    for name in (*SERVICES, WORKER):
        for dep, spec in services[name].get("depends_on", {}).items():
            assert dep in services and spec["condition"] == "service_healthy", (name, dep)
    assert services["teacher"]["depends_on"].keys() >= {"redis", "memory"}
    assert services[WORKER]["depends_on"].keys() >= {"redis", "memory"}


def test_teacher_workers_scale_and_state_lives_in_volumes(config: dict[str, Any]) -> None:
    services = config["services"]
    teacher, worker = services["teacher"], services[WORKER]
    for svc in (teacher, worker):
        assert "container_name" not in svc and "ports" not in svc
        assert svc["environment"]["TELLDRIVE_TEACHER_REDIS_URL"] == "redis://redis:6379/0"
        assert svc["environment"]["TELLDRIVE_TEACHER_MEMORY_URL"] == "http://memory:8001"
    assert teacher["environment"]["TELLDRIVE_TEACHER_QUEUE_WORKERS"] == "0"  # workers consume
    assert worker["deploy"]["replicas"] == TEACHER_WORKERS  # as many as `telldrive up` starts
    assert int(worker["environment"]["TELLDRIVE_TEACHER_CLAIM_IDLE_MS"]) < 30_000
    trainer_env = services["trainer"]["environment"]
    assert trainer_env["TELLDRIVE_TRAINER_TEACHER_URL"] == "http://teacher:8002"  # /reflect
    assert services["memory"]["environment"]["TELLDRIVE_MEMORY_DB_PATH"].startswith("/data/")
    assert set(config["volumes"]) >= {"redis-data", "memory-data", "models", "runs"}
    for name in (*SERVICES, WORKER):
        assert "TELLDRIVE_API_TOKEN" in services[name]["environment"], name
