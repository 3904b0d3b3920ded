"""Runs: a queue of training requests, their worker processes, and a state file that outlives
the service (``<runs_dir>/runs.json``, replaced atomically on every change).

A worker is ``telldrive train ... --out <runs_dir>/<id> --no-progress``; its stdout and stderr go
to ``<runs_dir>/<id>/worker.log`` and its progress is read from the run's ``log.jsonl``.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import re
import secrets
import signal
import subprocess
import threading
import time
from pathlib import Path
from typing import Any

from pydantic import BaseModel, Field

from services.trainer.models import DONE, train_config
from services.trainer.settings import Settings
from telldrive.schemas import Progress, RunBase, RunRequest, RunView, Video

log = logging.getLogger("telldrive.trainer")

STATE_FILE = "runs.json"
#: the TrainConfig a run's worker trains (`telldrive train --config`), in its run dir
CONFIG_FILE = "config.json"
STATE_VERSION = 1


class NotFound(LookupError):
    pass


class Conflict(RuntimeError):
    pass


class RunRecord(RunBase):
    stop_requested_at: float | None = None


class StateFile(BaseModel):
    version: int = STATE_VERSION
    runs: list[RunRecord] = Field(default_factory=list)


def read_progress(out: Path, steps: int) -> Progress:
    """Steps done, the latest train and eval records, from the run's log.jsonl."""
    progress = Progress(steps=steps)
    selected: float | None = None
    try:
        text = (out / "log.jsonl").read_text()
    except OSError:
        return progress
    for line in text.splitlines():
        try:
            record = json.loads(line)
        except json.JSONDecodeError:  # a line being written
            continue
        if not isinstance(record, dict):
            continue
        kind = record.get("type")
        if kind in ("train", "reflect"):
            counts = {k: v for k, v in record.items() if k.startswith("reflect_")}
            progress.reflect = counts or progress.reflect
        if kind == "train":
            progress.latest_train = record
            progress.iterations = int(record.get("iteration", progress.iterations))
            progress.steps_done = int(record.get("step", progress.steps_done))
        elif kind == "eval":
            progress.latest_eval = record
            success = record.get("success_rate")
            if isinstance(success, int | float):
                best = progress.best_success
                progress.best_success = success if best is None else max(best, success)
        elif kind == "select" and isinstance(record.get("success_rate"), int | float):
            selected = (
                record["success_rate"]
                if selected is None
                else max(selected, record["success_rate"])
            )
        elif kind == "publish":
            progress.published_version = str(record.get("version"))
    if selected is not None:  # the best checkpoint was chosen on the validation episodes
        progress.best_success = selected
    progress.fraction = min(1.0, progress.steps_done / steps) if steps else 0.0
    return progress


def _pid_alive(pid: int, out: str) -> bool:
    """True if ``pid`` is alive and is a worker of the run in ``out`` (not a reused pid)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return False
    try:
        cmdline = Path(f"/proc/{pid}/cmdline").read_bytes().decode(errors="replace")
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return True  # no /proc: trust kill(0)
    if stat.rsplit(")", 1)[-1].split()[0] == "Z":
        return False
    return out in cmdline


def _tail(path: Path, lines: int = 3) -> str | None:
    try:
        text = path.read_text(errors="replace").strip().splitlines()
    except OSError:
        return None
    return " | ".join(text[-lines:]) if text else None


#: what a video's file name may be: no path, no hidden file
VIDEO_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]*\.(mp4|gif)")
MEDIA_TYPES = {".mp4": "video/mp4", ".gif": "image/gif"}


class RunManager:
    """Thread-safe; ``tick()`` (called every ``poll_s``) reaps workers and starts queued runs."""

    def __init__(self, settings: Settings) -> None:
        self.settings = settings
        self.root = Path(settings.runs_dir)
        self.root.mkdir(parents=True, exist_ok=True)
        self._lock = threading.RLock()
        self._runs: dict[str, RunRecord] = {}
        self._procs: dict[str, subprocess.Popen[bytes]] = {}
        self._load()

    # -- state file --------------------------------------------------------------------------

    @property
    def state_path(self) -> Path:
        return self.root / STATE_FILE

    def _load(self) -> None:
        if not self.state_path.exists():
            return
        state = StateFile.model_validate_json(self.state_path.read_text())
        self._runs = {r.id: r for r in state.runs}
        for run in self._runs.values():
            if run.status == "running" and not (
                run.pid is not None and _pid_alive(run.pid, run.out)
            ):
                self._finish(run, None, "the worker ended while the service was down")
        self._save()

    def _save(self) -> None:
        state = StateFile(runs=list(self._runs.values()))
        tmp = self.state_path.with_suffix(".json.tmp")
        with tmp.open("w") as f:
            f.write(state.model_dump_json(indent=1))
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, self.state_path)

    # -- API ---------------------------------------------------------------------------------

    def submit(self, request: RunRequest) -> RunView:
        with self._lock:
            run_id = f"{time.strftime('%Y%m%d-%H%M%S')}-{request.scenario}-{secrets.token_hex(3)}"
            run = RunRecord(
                id=run_id,
                status="queued",
                request=request,
                out=str(self.root / run_id),
                created_at=time.time(),
            )
            self._runs[run_id] = run
            self._save()
            self.tick()
            return self.view(run_id)

    def _run(self, run_id: str) -> RunRecord:
        """The run (call under the lock); NotFound for an unknown id."""
        run = self._runs.get(run_id)
        if run is None:
            raise NotFound(f"no run {run_id!r}")
        return run

    def view(self, run_id: str) -> RunView:
        with self._lock:
            run = self._run(run_id)
            data = run.model_dump(exclude={"stop_requested_at"})
        progress = None
        if run.status != "queued":
            progress = read_progress(Path(run.out), run.request.steps)
        return RunView(**data, progress=progress)

    def videos(self, run_id: str) -> list[Video]:
        """The run's videos, newest first."""
        directory = self._videos_dir(run_id)
        out = []
        if directory.is_dir():
            for f in directory.iterdir():
                if not f.is_file() or not VIDEO_NAME.fullmatch(f.name):
                    continue
                st = f.stat()
                step = re.match(r"best-step(\d+)-", f.name)
                out.append(
                    Video(
                        name=f.name,
                        url=f"/runs/{run_id}/videos/{f.name}",
                        media_type=MEDIA_TYPES[f.suffix],
                        step=int(step.group(1)) if step else None,
                        size_bytes=st.st_size,
                        modified=st.st_mtime,
                    )
                )
        out.sort(key=lambda v: (v.modified, v.name), reverse=True)
        return out

    def video_file(self, run_id: str, name: str) -> Path:
        """The file of one video; NotFound for an unknown run, a name that is not a video's,
        or one that was pruned."""
        directory = self._videos_dir(run_id)
        if not VIDEO_NAME.fullmatch(name):
            raise NotFound(f"no video {name!r}: names are like best-step00000200-merge-seed0.mp4")
        path = directory / name
        if not path.is_file():
            raise NotFound(f"run {run_id!r} has no video {name!r} (pruned, or not recorded yet)")
        return path

    def _videos_dir(self, run_id: str) -> Path:
        with self._lock:
            run = self._run(run_id)
            return Path(run.out) / "videos"

    def views(self) -> list[RunView]:
        with self._lock:
            ids = sorted(self._runs, key=lambda i: self._runs[i].created_at)
        return [self.view(i) for i in ids]

    def counts(self) -> dict[str, int]:
        with self._lock:
            out: dict[str, int] = {}
            for run in self._runs.values():
                out[run.status] = out.get(run.status, 0) + 1
            return out

    def stop(self, run_id: str) -> RunView:
        with self._lock:
            run = self._run(run_id)
            if run.status in DONE:
                raise Conflict(f"run {run_id!r} is already {run.status}")
            run.stop_requested = True
            if run.status == "queued":
                run.status = "stopped"
                run.finished_at = time.time()
            elif run.stop_requested_at is None:
                run.stop_requested_at = time.time()
                self._signal(run, signal.SIGTERM)
            self._save()
        return self.view(run_id)

    # -- workers -----------------------------------------------------------------------------

    def _signal(self, run: RunRecord, sig: int) -> None:
        if run.pid is None:
            return
        with contextlib.suppress(ProcessLookupError):
            os.kill(run.pid, sig)  # the worker alone: it stops its env processes itself

    def command(self, run: RunRecord) -> list[str]:
        out = Path(run.out)
        cmd = [*self.settings.worker_command, f"--config={out / CONFIG_FILE}"]
        cmd += [f"--out={out}", "--no-progress"]
        if self.settings.registry:
            cmd.append(f"--registry={self.settings.registry}")
        if self.settings.redis_url:
            cmd.append(f"--redis-url={self.settings.redis_url}")
        if self.settings.videos:
            cmd.append(f"--videos={self.settings.videos}")
        return cmd

    def worker_env(self) -> dict[str, str]:
        """The service's environment, with the teacher's token for /reflect (not on argv)."""
        env = dict(os.environ)
        token = self.settings.teacher_token or self.settings.api_token
        if token is not None:
            env["TELLDRIVE_REFLECT_TOKEN"] = token.get_secret_value()
        return env

    def _start(self, run: RunRecord) -> None:
        out = Path(run.out)
        out.mkdir(parents=True, exist_ok=True)
        # the worker trains exactly this (telldrive train --config), and rewrites it unchanged
        try:
            config = train_config(run.request, self.settings)
            (out / CONFIG_FILE).write_text(config.model_dump_json(indent=2))
        except (ValueError, OSError) as exc:  # ValidationError, LLMConfigError: settings changed
            run.status = "failed"
            run.error = f"cannot write the run's config: {exc}"
            run.finished_at = time.time()
            return
        cmd = self.command(run)
        with (out / "worker.log").open("ab") as logf:
            try:
                proc = subprocess.Popen(
                    cmd,
                    stdin=subprocess.DEVNULL,
                    stdout=logf,
                    stderr=subprocess.STDOUT,
                    env=self.worker_env(),
                    start_new_session=True,  # a Ctrl-C meant for the service does not reach it
                )
            except OSError as exc:
                run.status = "failed"
                run.error = f"cannot start the worker: {exc}"
                run.finished_at = time.time()
                return
        self._procs[run.id] = proc
        run.status = "running"
        run.pid = proc.pid
        run.started_at = time.time()
        log.info("run %s started (pid %d): %s", run.id, proc.pid, " ".join(cmd))

    def _finish(self, run: RunRecord, returncode: int | None, why: str | None = None) -> None:
        run.returncode = returncode
        run.finished_at = time.time()
        if run.stop_requested:
            run.status = "stopped"
        elif returncode == 0:
            run.status = "finished"
        elif returncode is None:
            done = read_progress(Path(run.out), run.request.steps).steps_done
            run.status = "finished" if done >= run.request.steps else "failed"
            if run.status == "failed":
                run.error = why or "the worker ended"
        else:
            run.status = "failed"
            run.error = _tail(Path(run.out) / "worker.log") or f"worker exited with {returncode}"
        self._procs.pop(run.id, None)
        log.info("run %s %s (returncode %s)", run.id, run.status, returncode)

    def tick(self) -> None:
        """Reap ended workers, escalate overdue stops, start queued runs while slots are free."""
        with self._lock:
            changed = False
            now = time.time()
            for run in self._runs.values():
                if run.status != "running":
                    continue
                proc = self._procs.get(run.id)
                if proc is not None:
                    rc = proc.poll()
                    if rc is not None:
                        self._finish(run, rc)
                        changed = True
                        continue
                elif run.pid is None or not _pid_alive(run.pid, run.out):  # adopted worker
                    self._finish(run, None)
                    changed = True
                    continue
                overdue = run.stop_requested_at is not None and (
                    now - run.stop_requested_at > self.settings.stop_grace_s
                )
                if overdue:
                    self._signal(run, signal.SIGKILL)
            running = sum(r.status == "running" for r in self._runs.values())
            for run in sorted(self._runs.values(), key=lambda r: r.created_at):
                if running >= self.settings.max_parallel:
                    break
                if run.status == "queued":
                    self._start(run)
                    running += run.status == "running"
                    changed = True
            if changed:
                self._save()

    def shutdown(self) -> None:
        """Stop running workers (settings.stop_runs_on_shutdown) and wait for them."""
        if not self.settings.stop_runs_on_shutdown:
            return
        with self._lock:
            active = [r for r in self._runs.values() if r.status == "running"]
            for run in active:
                run.stop_requested = True
                run.error = run.error or "stopped by the trainer service's shutdown"
                self._signal(run, signal.SIGTERM)
            self._save()
        deadline = time.monotonic() + self.settings.stop_grace_s
        for run in active:
            proc = self._procs.get(run.id)
            if proc is not None:
                try:
                    proc.wait(max(0.0, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()
            else:
                while run.pid and _pid_alive(run.pid, run.out) and time.monotonic() < deadline:
                    time.sleep(0.05)
                if run.pid and _pid_alive(run.pid, run.out):
                    self._signal(run, signal.SIGKILL)
        with self._lock:
            for run in active:
                proc = self._procs.get(run.id)
                self._finish(run, proc.returncode if proc is not None else None)
            self._save()

    def snapshot(self) -> list[dict[str, Any]]:
        """Per run: id, status, scenario, algo and progress (for /metrics)."""
        return [v.model_dump() for v in self.views()]
