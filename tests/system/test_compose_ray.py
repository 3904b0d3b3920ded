"""docker-compose.yml's ``ray`` profile: a Ray head, scalable Ray workers, and the trainer's runs
pointed at the head (``docker-compose --profile ray config``; no Docker engine needed)."""

from __future__ import annotations

import re

import pytest

from tests.system.test_compose import COMPOSE, ROOT, compose_config

pytestmark = pytest.mark.skipif(
    COMPOSE is None,
    reason="docker-compose is not installed (Debian: apt-get install docker-compose)",
)


def test_ray_profile_has_a_head_and_scalable_workers() -> None:
    services = compose_config("--profile", "ray")["services"]
    head, worker = services["ray-head"], services["ray-worker"]
    assert head["profiles"] == ["ray"] and worker["profiles"] == ["ray"]
    assert head["command"][:3] == ["ray", "start", "--head"]
    assert "--port=6379" in head["command"] and "--ray-client-server-port=10001" in head["command"]
    assert "--block" in head["command"] and "--block" in worker["command"]
    assert worker["command"][:3] == ["ray", "start", "--address=ray-head:6379"]
    assert "container_name" not in worker and "ports" not in worker  # --scale ray-worker=N
    assert worker["deploy"]["replicas"] >= 1
    assert worker["depends_on"]["ray-head"]["condition"] == "service_healthy"
    assert head["healthcheck"]["test"][:2] == ["CMD", "ray"]
    assert head["image"] == services["trainer"]["image"]  # the image with the ray extra


def test_the_trainers_runs_point_at_the_head() -> None:
    env = compose_config()["services"]["trainer"]["environment"]
    assert env["TELLDRIVE_RAY_ADDRESS"] == "ray://ray-head:10001"
    assert env["TELLDRIVE_TRAIN_BACKEND"] == "local"  # ray with TELLDRIVE_TRAIN_BACKEND=ray
    dockerfile = (ROOT / "Dockerfile").read_text()
    extras = re.search(r'pip install "\.\[([a-z,]+)\]"', dockerfile)
    assert extras is not None and "ray" in extras.group(1).split(","), dockerfile
    assert "video" in extras.group(1).split(",")  # the trainer service records MP4s


def test_the_cli_reads_the_variables_the_compose_file_sets() -> None:
    """`telldrive train` (what the trainer service runs) takes its backend from them."""
    from typer.testing import CliRunner

    from telldrive.cli import app

    args = ["train", "--scenario", "intersection", "--no-progress"]
    r = CliRunner().invoke(app, args, env={"TELLDRIVE_TRAIN_BACKEND": "spark"})
    assert r.exit_code == 2 and "--backend: unknown backend 'spark'" in r.output
