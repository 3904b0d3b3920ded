"""The model registry: versioned checkpoints per scenario and an atomically replaced pointer.

Layout::

    <root>/<scenario>/v1/            a copy of a checkpoint (model.safetensors, meta.json)
    <root>/<scenario>/v1/golden.json the policy's output on ``golden_observation`` at publish
    <root>/<scenario>/v1/publish.json when, from where, and its evaluation score (or null)
    <root>/<scenario>/CURRENT        {"version": 2, "history": [1], "score": ...}: what to serve

A version directory is written under a temporary name and renamed into place, so a reader sees
a whole checkpoint or none. The pointer is replaced with write-temp + ``os.replace`` under a
lock file, so concurrent publishers never lose each other's update. ``history`` holds the
versions served before, most recent last: ``rollback`` pops it. With a Redis URL, each change is
announced on ``CHANNEL`` as JSON ``{"scenario", "version", "event"}``; the student service
reloads on it.

A version may carry a ``Score`` (its evaluation success rate and mean return, recorded at publish
time; the pointer carries the served version's). ``publish(..., only_if_better=True)``, what the
trainer does, refuses (``NotBetter``) a checkpoint that scores lower than the served version, or
any checkpoint when the served version has no recorded score; a plain ``publish`` (``telldrive
publish``) always publishes.
"""

from __future__ import annotations

import fcntl
import json
import math
import os
import re
import shutil
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Literal

import numpy as np

from telldrive.schemas import SCENARIOS, golden_observation

FORMAT = "telldrive-registry/1"
POINTER = "CURRENT"
GOLDEN = "golden.json"
PUBLISH_META = "publish.json"
#: The Redis pub/sub channel that announces a changed pointer.
CHANNEL = "telldrive:models"
_VERSION = re.compile(r"^v([1-9][0-9]*)$")
CHECKPOINT_FILES = ("model.safetensors", "meta.json")
#: Mode of the published files (a checkpoint written by safetensors is 0600; copy2 keeps it).
FILE_MODE = 0o644

Event = Literal["publish", "rollback", "set"]


class RegistryError(ValueError):
    """A registry operation that cannot be done; the message says why."""


class AnnounceError(RegistryError):
    """The pointer changed, but the Redis announcement failed (subscribers reload later)."""

    def __init__(self, message: str, pointer: Pointer) -> None:
        super().__init__(message)
        self.pointer = pointer


class NotBetter(RegistryError):
    """``only_if_better``: the served version scores higher (or has no score); nothing changed."""

    def __init__(self, message: str, served: Pointer) -> None:
        super().__init__(message)
        self.served = served


@dataclass(frozen=True)
class Score:
    """A version's evaluation at publish time: compared by success rate, then mean return."""

    success_rate: float
    mean_return: float | None = None

    def __post_init__(self) -> None:
        if not (math.isfinite(self.success_rate) and 0.0 <= self.success_rate <= 1.0):
            raise RegistryError(f"success_rate must be in [0, 1], got {self.success_rate}")
        if self.mean_return is not None and not math.isfinite(self.mean_return):
            raise RegistryError(f"mean_return must be finite, got {self.mean_return}")

    def key(self) -> tuple[float, float]:
        ret = -math.inf if self.mean_return is None else self.mean_return
        return (self.success_rate, ret)

    def at_least(self, other: Score) -> bool:
        """At least as good as ``other``: higher success, or the same and no lower return."""
        return self.key() >= other.key()

    def as_dict(self) -> dict[str, Any]:
        return {"success_rate": self.success_rate, "mean_return": self.mean_return}

    @classmethod
    def parse(cls, data: Any) -> Score | None:
        if data is None:
            return None
        ret = data.get("mean_return")
        return cls(float(data["success_rate"]), None if ret is None else float(ret))

    def __str__(self) -> str:
        ret = "" if self.mean_return is None else f", mean return {self.mean_return:.3g}"
        return f"success {self.success_rate:.0%}{ret}"


@dataclass(frozen=True)
class Pointer:
    scenario: str
    version: int
    history: tuple[int, ...]  # versions served before, most recent last
    updated_at: str
    score: Score | None = None  # the served version's, when it was recorded

    @property
    def previous(self) -> int | None:
        return self.history[-1] if self.history else None

    def as_dict(self) -> dict[str, Any]:
        return {
            "format": FORMAT,
            "scenario": self.scenario,
            "version": self.version,
            "history": list(self.history),
            "updated_at": self.updated_at,
            "score": None if self.score is None else self.score.as_dict(),
        }


def _check_scenario(scenario: str) -> None:
    if scenario not in SCENARIOS:
        raise RegistryError(
            f"unknown scenario {scenario!r}; expected one of {', '.join(SCENARIOS)}"
        )


def version_dir(root: Path | str, scenario: str, version: int) -> Path:
    return Path(root) / scenario / f"v{version}"


def versions(root: Path | str, scenario: str) -> list[int]:
    """Published versions of a scenario, oldest first."""
    _check_scenario(scenario)
    base = Path(root) / scenario
    if not base.is_dir():
        return []
    found = [m for p in base.iterdir() if p.is_dir() and (m := _VERSION.match(p.name))]
    return sorted(int(m.group(1)) for m in found)


def current(root: Path | str, scenario: str) -> Pointer | None:
    """The pointer of a scenario, or None when nothing was published."""
    _check_scenario(scenario)
    path = Path(root) / scenario / POINTER
    try:
        data = json.loads(path.read_text())
        return Pointer(
            scenario=str(data["scenario"]),
            version=int(data["version"]),
            history=tuple(int(v) for v in data.get("history", [])),
            updated_at=str(data.get("updated_at", "")),
            score=Score.parse(data.get("score")),
        )
    except FileNotFoundError:
        return None
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
        raise RegistryError(f"unreadable pointer {str(path)!r}: {exc}") from None


def version_score(root: Path | str, scenario: str, version: int) -> Score | None:
    """The score recorded when ``version`` was published (None: none recorded)."""
    path = version_dir(root, scenario, version) / PUBLISH_META
    try:
        return Score.parse(json.loads(path.read_text()).get("score"))
    except FileNotFoundError:
        return None
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
        raise RegistryError(f"unreadable {str(path)!r}: {exc}") from None


def read_golden(directory: Path) -> dict[str, Any] | None:
    """The reference output stored at publish time, or None for a version without one."""
    try:
        data = json.loads((Path(directory) / GOLDEN).read_text())
    except FileNotFoundError:
        return None
    except (OSError, ValueError) as exc:
        raise RegistryError(f"unreadable {GOLDEN} in {str(directory)!r}: {exc}") from None
    if not isinstance(data, dict):
        raise RegistryError(f"{GOLDEN} in {str(directory)!r} is not an object")
    return data


def _golden(checkpoint: Path, scenario: str) -> dict[str, Any]:
    """Load the checkpoint (refusing a wrong scenario) and record its output on the golden input."""
    import torch

    from telldrive.rl.checkpoint import CheckpointError, load_checkpoint

    try:
        policy, _, spec, _, _ = load_checkpoint(checkpoint, scenario)
    except CheckpointError as exc:
        raise RegistryError(str(exc)) from None
    obs = torch.from_numpy(golden_observation(spec.shape))[None]
    with torch.inference_mode():
        out = policy.eval()(obs)
    logits, value = out.logits[0].double().tolist(), float(out.value[0])
    if not all(np.isfinite(logits)) or not np.isfinite(value):
        raise RegistryError(f"checkpoint {str(checkpoint)!r} gives non-finite outputs")
    return {"shape": list(spec.shape), "logits": logits, "value": value}


@contextmanager
def _locked(root: Path, scenario: str) -> Iterator[Path]:
    base = root / scenario
    base.mkdir(parents=True, exist_ok=True)
    with open(base / ".lock", "a") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield base
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def _write_pointer(base: Path, pointer: Pointer) -> None:
    tmp = base / f".{POINTER}.{uuid.uuid4().hex}.tmp"
    tmp.write_text(json.dumps(pointer.as_dict(), indent=2))
    os.replace(tmp, base / POINTER)


def _now() -> str:
    return datetime.now(UTC).isoformat(timespec="milliseconds")


def _move(
    root: Path, scenario: str, version: int, history: list[int], redis_url: str | None, event: Event
) -> Pointer:
    score = version_score(root, scenario, version)
    pointer = Pointer(scenario, version, tuple(history), _now(), score)
    _write_pointer(root / scenario, pointer)
    if redis_url:
        try:
            announce(redis_url, scenario, version, event)
        except Exception as exc:  # redis-py raises its own ConnectionError / TimeoutError types
            raise AnnounceError(
                f"{scenario} now points at v{version}, but announcing it on {redis_url} "
                f"failed: {exc}",
                pointer,
            ) from None
    return pointer


def checkpoint_score(checkpoint: Path | str) -> tuple[Score | None, str]:
    """The score a checkpoint's own evaluation recorded (``meta.json`` ``eval``, written by the
    trainer for the policy it evaluated), and a line saying where it came from; None when the
    checkpoint has none (a ``last`` checkpoint saved between evaluations, an older one)."""
    src = Path(checkpoint)
    if src.name in CHECKPOINT_FILES and src.is_file():
        src = src.parent
    try:
        meta = json.loads((src / "meta.json").read_text())
        ev = meta.get("eval")
        if not isinstance(ev, dict):
            raise KeyError("eval")
        ret = ev.get("mean_return")
        score = Score(float(ev["success_rate"]), None if ret is None else float(ret))
    except (OSError, ValueError, KeyError, TypeError, RegistryError):
        return None, (
            "note: the checkpoint records no evaluation of its own; publishing without a score "
            "(pass --success-rate to give one)"
        )
    episodes = ev.get("episodes")
    where = f"{episodes} episodes" if isinstance(episodes, int) else "its evaluation"
    return (
        score,
        f"score from the checkpoint's evaluation ({where} at step {ev.get('step')}): {score}",
    )


def publish(
    checkpoint: Path | str,
    root: Path | str,
    scenario: str,
    redis_url: str | None = None,
    validate: bool = True,
    score: Score | None = None,
    only_if_better: bool = False,
) -> Pointer:
    """Copy a checkpoint into the next version of ``scenario`` and point CURRENT at it.

    With ``validate`` (the default) the checkpoint is loaded first: a checkpoint for another
    scenario, or one that does not load, is refused and nothing changes. ``score`` is recorded
    with the version. With ``only_if_better`` (``score`` required) it is published only when
    nothing is served yet or the served version has a score that ``score`` is at least as good
    as; otherwise ``NotBetter`` is raised and nothing changes.
    """
    _check_scenario(scenario)
    if only_if_better and score is None:
        raise RegistryError("only_if_better needs the checkpoint's score")
    src, root = Path(checkpoint), Path(root)
    if src.name in CHECKPOINT_FILES and src.is_file():
        src = src.parent  # the checkpoint's file names its directory
    missing = [f for f in CHECKPOINT_FILES if not (src / f).is_file()]
    if missing:
        raise RegistryError(f"no checkpoint at {str(src)!r} ({', '.join(missing)} missing)")
    golden = _golden(src, scenario) if validate else None
    base = root / scenario
    base.mkdir(parents=True, exist_ok=True)
    staging = base / f".staging-{uuid.uuid4().hex}"
    staging.mkdir()
    try:
        for name in CHECKPOINT_FILES:
            shutil.copy2(src / name, staging / name)
            os.chmod(staging / name, FILE_MODE)  # served by a student that may be another user
        if golden is not None:
            (staging / GOLDEN).write_text(json.dumps(golden))
        meta = {
            "source": str(src.resolve()),
            "published_at": _now(),
            "score": None if score is None else score.as_dict(),
        }
        (staging / PUBLISH_META).write_text(json.dumps(meta, indent=2))
        with _locked(root, scenario):
            old = current(root, scenario)
            if only_if_better and old is not None:
                assert score is not None
                if old.score is None:
                    raise NotBetter(
                        f"{scenario} v{old.version} is served without a recorded score; "
                        "not replacing it (publish by hand, or force)",
                        old,
                    )
                if not score.at_least(old.score):
                    raise NotBetter(
                        f"{scenario} v{old.version} scores better ({old.score}) than this "
                        f"checkpoint ({score})",
                        old,
                    )
            version = max(versions(root, scenario), default=0) + 1
            os.rename(staging, version_dir(root, scenario, version))
            history = [*old.history, old.version] if old is not None else []
            return _move(root, scenario, version, history, redis_url, "publish")
    finally:
        if staging.exists():
            shutil.rmtree(staging, ignore_errors=True)


def set_current(
    root: Path | str, scenario: str, version: int, redis_url: str | None = None
) -> Pointer:
    """Point CURRENT at an existing version (the one served before goes into the history)."""
    _check_scenario(scenario)
    root = Path(root)
    with _locked(root, scenario):
        if version not in versions(root, scenario):
            raise RegistryError(f"scenario {scenario!r} has no version {version}")
        old = current(root, scenario)
        if old is not None and old.version == version:
            return old
        history = [*old.history, old.version] if old is not None else []
        return _move(root, scenario, version, history, redis_url, "set")


def rollback(root: Path | str, scenario: str, redis_url: str | None = None) -> Pointer:
    """Point CURRENT back at the version served before it."""
    _check_scenario(scenario)
    root = Path(root)
    with _locked(root, scenario):
        old = current(root, scenario)
        if old is None:
            raise RegistryError(f"nothing was published for scenario {scenario!r}")
        history = list(old.history)
        present = set(versions(root, scenario))
        while history and history[-1] not in present:
            history.pop()  # a version deleted by hand is skipped
        if not history:
            raise RegistryError(
                f"scenario {scenario!r} has no version before v{old.version} to roll back to"
            )
        return _move(root, scenario, history.pop(), history, redis_url, "rollback")


def announce(redis_url: str, scenario: str, version: int, event: Event = "publish") -> int:
    """Publish the change on ``CHANNEL``; returns how many subscribers received it."""
    import redis

    client = redis.Redis.from_url(redis_url, socket_timeout=5, socket_connect_timeout=5)
    try:
        message = json.dumps({"scenario": scenario, "version": version, "event": event})
        return int(client.publish(CHANNEL, message))
    finally:
        client.close()
