"""``telldrive up``: the whole system on one machine (a local redis-server, SQLite files, the
services as local processes), all state under one data directory.

The command table here (``SERVICES``, ``DEFAULT_PORTS``, ``serve_args``, ``worker_args``) is the
one source of truth for how each process is started; docker-compose.yml runs the same commands
(tested). Next to the teacher service run ``TEACHER_WORKERS`` queue workers, each its own process
(``telldrive teacher worker``); one that dies after running a while is restarted, while any other
process that dies stops everything.
"""

from __future__ import annotations

import contextlib
import os
import random
import shutil
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import IO, TYPE_CHECKING

import typer

from telldrive.cli.common import fail

if TYPE_CHECKING:
    import httpx

#: Start order; shutdown goes the other way.
SERVICES: tuple[str, ...] = ("memory", "teacher", "student", "trainer", "dashboard")
DEFAULT_PORTS: dict[str, int] = {
    "memory": 8001,
    "teacher": 8002,
    "student": 8003,
    "trainer": 8004,
    "dashboard": 8005,
}
#: The probe ``telldrive up`` waits on and compose's health check asks (2xx: healthy), per
#: service: readiness (/readyz) where a dependent must wait until it can do its job (memory:
#: its index matches the table; trainer), liveness (/healthz) where nothing must wait for more
#: than a process that serves: the student serves (and reloads) before any model is published,
#: and the trainer that publishes one waits on it; a teacher whose LLM endpoint fails still
#: advises (the rule teacher's fallback), so training must not wait for the endpoint.
PROBES: dict[str, str] = {
    "memory": "/readyz",
    "teacher": "/healthz",
    "student": "/healthz",
    "trainer": "/readyz",
    "dashboard": "/healthz",
}
REDIS_PORT = 6379
BASE_PORT = DEFAULT_PORTS["memory"]
HOST = "127.0.0.1"
#: Teacher queue worker processes (``telldrive teacher worker``), named teacher-worker-1, -2, ...
TEACHER_WORKERS = 2
WORKER = "teacher-worker"
#: A worker that dies after running this long is restarted; sooner, it is taken as broken.
WORKER_MIN_UPTIME_S = 5.0
#: Default XAUTOCLAIM idle time for ``up``'s workers [ms]: under the trainer's 30 s deadline.
CLAIM_IDLE_MS = 10_000
#: Seconds each service may take to stop before it is killed (the trainer stops its workers).
STOP_TIMEOUT_S = {"trainer": 45.0}
DEFAULT_STOP_TIMEOUT_S = 15.0


def serve_args(name: str, host: str, port: int) -> list[str]:
    """Arguments of ``telldrive`` that start service ``name``: the same here and in compose."""
    return ["serve", name, "--host", host, "--port", str(port)]


def worker_args() -> list[str]:
    """Arguments of ``telldrive`` that start one teacher queue worker (here and in compose)."""
    return ["teacher", "worker", "--workers", "1"]


def ports(base_port: int = BASE_PORT) -> dict[str, int]:
    """Each service's port when memory's is ``base_port`` (the defaults keep their spacing)."""
    return {name: base_port + p - BASE_PORT for name, p in DEFAULT_PORTS.items()}


def service_env(
    name: str, data: Path, port_of: dict[str, int], redis_url: str, token: str | None
) -> dict[str, str]:
    """Environment variables ``telldrive up`` gives service ``name`` (over the caller's own)."""
    if name == "memory":
        return {"TELLDRIVE_MEMORY_DB_PATH": str(data / "memory.sqlite3")}
    if name in ("teacher", WORKER):
        env = {
            "TELLDRIVE_TEACHER_MEMORY_URL": f"http://{HOST}:{port_of['memory']}",
            "TELLDRIVE_TEACHER_REDIS_URL": redis_url,
            "TELLDRIVE_TEACHER_QUEUE_WORKERS": "0",  # the service: the worker processes consume
            # a dead worker's requests go to the other well within the trainer's advice deadline
            "TELLDRIVE_TEACHER_CLAIM_IDLE_MS": os.environ.get(
                "TELLDRIVE_TEACHER_CLAIM_IDLE_MS", str(CLAIM_IDLE_MS)
            ),
        }
        if token:
            env["TELLDRIVE_TEACHER_MEMORY_TOKEN"] = token
        return env
    if name == "student":
        return {
            "TELLDRIVE_STUDENT_REGISTRY": str(data / "models"),
            "TELLDRIVE_STUDENT_REDIS_URL": redis_url,
        }
    if name == "trainer":
        return {
            "TELLDRIVE_TRAINER_RUNS_DIR": str(data / "runs"),
            "TELLDRIVE_TRAINER_REGISTRY": str(data / "models"),
            "TELLDRIVE_TRAINER_REDIS_URL": redis_url,
            "TELLDRIVE_TRAINER_TEACHER_URL": f"http://{HOST}:{port_of['teacher']}",
        }
    if name == "dashboard":
        return {
            **{
                f"TELLDRIVE_DASHBOARD_{other.upper()}_URL": f"http://{HOST}:{port_of[other]}"
                for other in ("memory", "teacher", "student", "trainer")
            },
            "TELLDRIVE_DASHBOARD_RUNS_DIR": str(data / "runs"),
        }
    raise ValueError(f"unknown service {name!r}")


class _Stop(Exception):
    """SIGTERM (or SIGHUP) arrived."""


@dataclass
class _Child:
    name: str
    proc: subprocess.Popen[bytes]
    log: Path
    url: str | None = None
    handles: list[IO[bytes]] = field(default_factory=list)
    cmd: list[str] = field(default_factory=list)
    env: dict[str, str] = field(default_factory=dict)
    started_at: float = field(default_factory=time.monotonic)


def _port_free(port: int) -> bool:
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((HOST, port))
        except OSError:
            return False
    return True


def free_port_block(prefer_defaults: bool = False) -> tuple[int, int]:
    """A base port with the services' ports free after it, and a free redis port after those.

    With ``prefer_defaults``, the documented ports when they are all free.
    """
    n = len(SERVICES)
    if prefer_defaults and all(_port_free(p) for p in (*ports().values(), REDIS_PORT)):
        return BASE_PORT, REDIS_PORT
    # Below the kernel's ephemeral range: a port found free there can be taken by any outgoing
    # connection (a Redis or HTTP client's) before the service binds it, seconds later.
    low, _high = _ephemeral_range()
    rng = random.Random()
    for _ in range(200):
        if low - n - 1 > UNPRIVILEGED:
            base = rng.randrange(UNPRIVILEGED, low - n - 1)
        else:  # no room below it: a port the kernel hands out
            with socket.socket() as s:
                s.bind((HOST, 0))
                base = int(s.getsockname()[1])
        if base + n < 65536 and all(_port_free(p) for p in range(base, base + n + 1)):
            return base, base + n  # the services, then redis
    raise RuntimeError("no block of free ports")


#: The lowest port ``free_port_block`` picks from (well above the registered services' usual ports).
UNPRIVILEGED = 20_000


def _ephemeral_range() -> tuple[int, int]:
    """The kernel's range of ports for outgoing connections (Linux; elsewhere IANA's)."""
    try:
        low, high = Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()
        return int(low), int(high)
    except (OSError, ValueError):
        return 49152, 65535


def _tail(path: Path, lines: int = 5) -> str:
    try:
        text = path.read_text(errors="replace").strip().splitlines()
    except OSError:
        return ""
    return "\n".join("    " + line for line in text[-lines:])


def _die_with_parent() -> None:
    """In the child: SIGTERM when ``up`` dies, even by SIGKILL (Linux; elsewhere a no-op)."""
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def _start(name: str, cmd: list[str], env: dict[str, str], log: Path) -> _Child:
    handle = log.open("ab")
    proc = subprocess.Popen(
        cmd,
        stdin=subprocess.DEVNULL,
        stdout=handle,
        stderr=subprocess.STDOUT,
        env=env,
        start_new_session=True,  # Ctrl-C reaches `up` alone; it stops the children in order
        preexec_fn=_die_with_parent if sys.platform == "linux" else None,
    )
    return _Child(name, proc, log, handles=[handle], cmd=cmd, env=env)


def _restart(child: _Child) -> None:
    """Start a dead worker again with the same command, environment and log."""
    for h in child.handles:
        h.close()
    fresh = _start(child.name, child.cmd, child.env, child.log)
    child.proc, child.handles, child.started_at = fresh.proc, fresh.handles, fresh.started_at


def _wait_redis(child: _Child, port: int, deadline: float) -> None:
    import redis

    client = redis.Redis(host=HOST, port=port)
    try:
        while True:
            try:
                client.ping()
                return
            except redis.ConnectionError:
                if child.proc.poll() is not None or time.monotonic() > deadline:
                    raise RuntimeError(
                        f"redis-server did not start (log: {child.log}):\n{_tail(child.log)}"
                    ) from None
                time.sleep(0.05)
    finally:
        client.close()


def _state(response: httpx.Response) -> str | None:
    """The ``state`` line of a probe's body (services/_http/health.py), if it has one."""
    try:
        body = response.json()
    except ValueError:
        return None
    state = body.get("state") if isinstance(body, dict) else None
    return None if state is None else str(state)


def _wait_healthy(children: list[_Child], deadline: float) -> None:
    """Until every service answers 2xx on its probe (``PROBES``); the last state of those that
    do not is in the error."""
    import httpx

    pending = [c for c in children if c.url is not None]
    why: dict[str, str] = {}
    while pending:
        for child in list(pending):
            if child.proc.poll() is not None:
                raise RuntimeError(
                    f"{child.name} exited with {child.proc.returncode} "
                    f"(log: {child.log}):\n{_tail(child.log)}"
                )
            probe = PROBES.get(child.name, "/healthz")
            # named without the word "ready": callers wait for "ready" in up's output
            kind = "readiness" if probe == "/readyz" else "liveness"
            try:
                r = httpx.get(f"{child.url}{probe}", timeout=2.0)
            except httpx.HTTPError as exc:
                why[child.name] = f"{kind}: {type(exc).__name__}"
                continue
            if r.is_success:
                pending.remove(child)
            else:
                why[child.name] = f"{kind} {r.status_code}: {_state(r) or r.text[:200]}"
        if pending and time.monotonic() > deadline:
            names = "; ".join(f"{c.name} ({why.get(c.name, 'no answer')})" for c in pending)
            raise RuntimeError(
                f"did not come up in time: {names} (logs under {pending[0].log.parent})"
            )
        if pending:
            time.sleep(0.1)


def _stop_all(children: list[_Child]) -> None:
    """SIGTERM the services (trainer first), wait, kill the overdue; then redis."""
    services = [c for c in reversed(children) if c.name != "redis"]
    redis_children = [c for c in children if c.name == "redis"]
    for group in (services, redis_children):
        for child in group:
            if child.proc.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    child.proc.terminate()
        for child in group:
            timeout = STOP_TIMEOUT_S.get(child.name, DEFAULT_STOP_TIMEOUT_S)
            try:
                child.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                typer.echo(f"{child.name} did not stop in {timeout:.0f} s: killed", err=True)
                child.proc.kill()
                child.proc.wait()
            for h in child.handles:
                h.close()


def up_cmd(
    data_dir: str = typer.Option(
        "telldrive-data", "--data-dir", help="SQLite file, model registry, runs, redis, logs"
    ),
    base_port: int = typer.Option(
        BASE_PORT,
        "--base-port",
        help="memory's port; teacher, student, trainer, dashboard follow it",
    ),
    redis_port: int = typer.Option(REDIS_PORT, "--redis-port", help="local redis-server port"),
    timeout: float = typer.Option(120.0, help="seconds to wait for every service to be healthy"),
    students: bool = typer.Option(
        True,
        "--students/--no-students",
        help="seed an empty model registry with the bundled students (telldrive/students), "
        "so that /decide answers at once",
    ),
) -> None:
    """Start redis-server, memory, teacher (+2 queue workers), student, trainer, dashboard here.

    Ports: memory 8001, teacher 8002, student 8003, trainer 8004, dashboard 8005, redis 6379 (on
    127.0.0.1). TELLDRIVE_API_TOKEN and the other TELLDRIVE_* variables pass through. Ctrl-C
    stops everything.
    """

    redis_bin = shutil.which("redis-server")
    if redis_bin is None:
        fail("redis-server not found on PATH; install it: apt-get install redis-server")
    assert redis_bin is not None
    port_of = ports(base_port)
    wanted = {"redis": redis_port, **port_of}
    if not all(0 < p < 65536 for p in wanted.values()):
        fail(f"ports out of range: {wanted}")
    for name, port in wanted.items():
        if not _port_free(port):
            fail(f"port {port} ({name}) is in use; pick others with --base-port / --redis-port")
    data = Path(data_dir).resolve()
    for sub in ("redis", "logs", "models", "runs"):
        (data / sub).mkdir(parents=True, exist_ok=True)
    if students:
        from telldrive.bundled import seed_registry

        for b in seed_registry(data / "models"):
            typer.echo(f"registry: seeded {b.describe()}")
    logs = data / "logs"
    redis_url = f"redis://{HOST}:{redis_port}/0"
    token = os.environ.get("TELLDRIVE_API_TOKEN") or None

    def on_signal(_signum: int, _frame: FrameType | None) -> None:
        raise _Stop

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGTERM, signal.SIGHUP)}
    children: list[_Child] = []
    code = 0
    try:
        redis_cmd = [
            redis_bin, "--port", str(redis_port), "--bind", HOST, "--dir", str(data / "redis"),
            "--appendonly", "yes", "--save", "", "--daemonize", "no",
        ]  # fmt: skip
        children.append(_start("redis", redis_cmd, dict(os.environ), logs / "redis.log"))
        deadline = time.monotonic() + timeout
        _wait_redis(children[0], redis_port, deadline)
        python = [sys.executable, "-m", "telldrive.cli"]
        for name in SERVICES:
            env = {**os.environ, **service_env(name, data, port_of, redis_url, token)}
            cmd = [*python, *serve_args(name, HOST, port_of[name])]
            child = _start(name, cmd, env, logs / f"{name}.log")
            child.url = f"http://{HOST}:{port_of[name]}"
            children.append(child)
            if name == "teacher":
                env = {**os.environ, **service_env(WORKER, data, port_of, redis_url, token)}
                for i in range(1, TEACHER_WORKERS + 1):
                    log = logs / f"{WORKER}-{i}.log"
                    children.append(_start(f"{WORKER}-{i}", [*python, *worker_args()], env, log))
        _wait_healthy(children, deadline)
        typer.echo(f"telldrive up: data in {data}")
        typer.echo(f"  {'redis':8} {redis_url}")
        for child in children[1:]:
            if child.url is not None:
                typer.echo(f"  {child.name:8} {child.url}")
        workers = [c for c in children if c.name.startswith(WORKER)]
        pids = ", ".join(str(c.proc.pid) for c in workers)
        typer.echo(f"  {len(workers)} teacher queue workers (pids {pids})")
        typer.echo("ready; Ctrl-C stops everything", err=False)
        sys.stdout.flush()
        while True:
            for child in children:
                if child.proc.poll() is None:
                    continue
                message = (
                    f"{child.name} exited with {child.proc.returncode} "
                    f"(log: {child.log}):\n{_tail(child.log)}"
                )
                uptime = time.monotonic() - child.started_at
                if child.name.startswith(WORKER) and uptime >= WORKER_MIN_UPTIME_S:
                    _restart(child)
                    typer.echo(
                        f"{message}\nrestarted {child.name} (pid {child.proc.pid})", err=True
                    )
                    continue
                raise RuntimeError(message)
            time.sleep(0.5)
    except (KeyboardInterrupt, _Stop):
        typer.echo("stopping ...", err=True)
    except RuntimeError as exc:
        typer.echo(f"error: {exc}", err=True)
        code = 1
    finally:
        for s in previous:
            signal.signal(s, signal.SIG_IGN)
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        try:
            _stop_all(children)
        finally:
            for s, h in previous.items():
                signal.signal(s, h)
            signal.signal(signal.SIGINT, signal.default_int_handler)
    typer.echo("stopped", err=True)
    if code:
        raise typer.Exit(code)
