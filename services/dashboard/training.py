"""Training curves: from the trainer service (GET /runs) and from local log.jsonl.

The trainer's runs are ``RunView`` bodies (telldrive.schemas): the run's ``out`` folder and its
latest records (``progress.latest_train``, ``latest_eval``); see TrainerRuns.

Both sources give records shaped like the trainer's log: ``{"type": "train", "step", "ep_return",
"ep_success", "kl_to_teacher", "teacher_coverage", "lagrange_multiplier"}`` and ``{"type": "eval",
"step", "success_rate", "mean_return", "mean_speed"}``. A log line that is not such a record is
skipped (a line being written); a trainer whose GET /runs is not a list of runs is reported as
unavailable, with the reason, and the local runs are still shown.
"""

from __future__ import annotations

import asyncio
import json
import math
import re
from collections.abc import Iterable
from pathlib import Path
from typing import Any
from urllib.parse import quote

import httpx
from pydantic import TypeAdapter, ValidationError

from telldrive.schemas import RunView, Video
from telldrive.validation import one_line

TRAIN_KEYS = ("ep_return", "ep_success", "kl_to_teacher", "teacher_coverage", "lagrange_multiplier")
EVAL_KEYS = ("success_rate", "mean_return", "mean_speed")

Series = dict[str, list[list[float]]]
#: a run's directory, kept while merging the two sources (not sent to the page)
DIR_KEY = "_dir"
#: a video file name as the trainer service writes them (no path, no hidden file)
VIDEO_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]*\.(mp4|gif)")


def _number(value: Any) -> float | None:
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    x = float(value)
    return x if math.isfinite(x) else None


def _thin(points: list[list[float]], limit: int) -> list[list[float]]:
    """At most ``limit`` points, evenly strided, the last one always kept."""
    if len(points) <= limit:
        return points
    stride = math.ceil(len(points) / limit)
    thinned = points[::stride]
    if thinned[-1] is not points[-1]:
        thinned.append(points[-1])
    return thinned


def curves(records: Iterable[Any], max_points: int) -> dict[str, Series]:
    """``{"train": {key: [[step, value], ...]}, "eval": {...}}`` from log records."""
    out: dict[str, Series] = {"train": {}, "eval": {}}
    for rec in records:
        if not isinstance(rec, dict):
            continue
        kind = rec.get("type")
        keys = TRAIN_KEYS if kind == "train" else EVAL_KEYS if kind == "eval" else ()
        step = _number(rec.get("step"))
        if step is None:
            continue
        for key in keys:
            value = _number(rec.get(key))
            if value is not None:
                out[str(kind)].setdefault(key, []).append([step, value])
    for series in out.values():
        for key, points in series.items():
            series[key] = _thin(points, max_points)
    return out


def _has_points(run: dict[str, Any]) -> bool:
    return any(run["train"].values()) or any(run["eval"].values())


class LocalRuns:
    """Runs under a directory: every ``log.jsonl`` below it (the newest first), cached by mtime."""

    def __init__(self, root: str | Path, max_runs: int, max_points: int) -> None:
        self.root = Path(root)
        self.max_runs = max_runs
        self.max_points = max_points
        self._cache: dict[Path, tuple[tuple[int, int], dict[str, Any]]] = {}

    def _read(self, path: Path) -> dict[str, Any]:
        stat = path.stat()
        key = (stat.st_mtime_ns, stat.st_size)
        hit = self._cache.get(path)
        if hit is not None and hit[0] == key:
            return hit[1]
        records = _read_log(path)
        rel = path.parent.relative_to(self.root).as_posix()
        run = {
            "id": rel if rel != "." else self.root.name,
            "source": "local",
            DIR_KEY: str(path.parent.resolve()),
            **curves(records, self.max_points),
        }
        self._cache[path] = (key, run)
        return run

    def runs(self) -> list[dict[str, Any]]:
        if not self.root.is_dir():
            return []
        logs = sorted(
            self.root.rglob("log.jsonl"), key=lambda p: p.stat().st_mtime_ns, reverse=True
        )
        out = []
        for path in logs[: self.max_runs]:
            try:
                run = self._read(path)
            except OSError:
                continue
            if _has_points(run):
                out.append(run)
        return sorted(out, key=lambda r: r["id"])


def _read_log(path: Path) -> list[Any]:
    records = []
    with path.open(encoding="utf-8", errors="replace") as f:
        for line in f:
            try:
                records.append(json.loads(line))
            except ValueError:
                continue  # a line being written, or garbage
    return records


RUNS = TypeAdapter(list[RunView])
VIDEOS = TypeAdapter(list[Video])


class TrainerUnreadable(ValueError):
    """The trainer's GET /runs is not a list of runs (``RunView``); the message says why."""


class TrainerRuns:
    """Runs known to the trainer service: GET /runs, a list of ``RunView`` (telldrive.schemas).

    A run's curves come from its ``out`` folder's log.jsonl when that is readable here (the
    trainer on this machine), else from its ``progress.latest_train`` / ``latest_eval``,
    collected poll after poll.
    """

    def __init__(self, url: str, max_runs: int, max_points: int) -> None:
        self.url = url
        self.max_runs = max_runs
        self.max_points = max_points
        self._logs: dict[Path, tuple[tuple[int, int], list[Any]]] = {}
        self._seen: dict[str, dict[tuple[str, float], dict[str, Any]]] = {}

    def _out_log(self, out: str) -> list[Any]:
        if not out:
            return []
        path = Path(out) / "log.jsonl"
        try:
            stat = path.stat()
            key = (stat.st_mtime_ns, stat.st_size)
            hit = self._logs.get(path)
            if hit is None or hit[0] != key:
                hit = (key, _read_log(path))
                self._logs[path] = hit
            return hit[1]
        except OSError:
            return []

    def _progress(self, run: RunView) -> list[Any]:
        if run.progress is None:
            return []
        seen = self._seen.setdefault(run.id, {})
        for kind, rec in (("train", run.progress.latest_train), ("eval", run.progress.latest_eval)):
            step = _number(rec.get("step")) if rec is not None else None
            if rec is not None and step is not None:
                seen[(kind, step)] = {**rec, "type": kind}
        return [seen[k] for k in sorted(seen, key=lambda k: k[1])]

    def records(self, run: RunView) -> list[Any]:
        return self._out_log(run.out) or self._progress(run)

    async def runs(self, client: httpx.AsyncClient) -> list[dict[str, Any]]:
        """Raises httpx.HTTPError when the trainer does not answer, TrainerUnreadable when its
        listing is not a list of runs."""
        listing = await client.get(f"{self.url}/runs")
        listing.raise_for_status()
        try:
            views = RUNS.validate_json(listing.content)
        except ValidationError as exc:
            raise TrainerUnreadable(f"GET /runs is not a list of runs: {one_line(exc)}") from None
        out = []
        for view in views[-self.max_runs :]:
            found = await asyncio.to_thread(self.records, view)
            run: dict[str, Any] = {
                "id": view.id,
                "source": "trainer",
                **curves(found, self.max_points),
            }
            if view.out:
                run[DIR_KEY] = str(Path(view.out).resolve())
            if _has_points(run):
                run["video"] = await self.latest_video(client, view)
                out.append(run)
        return out

    async def latest_video(self, client: httpx.AsyncClient, run: RunView) -> dict[str, Any] | None:
        """The run's newest video (GET /runs/{id}/videos) as the dashboard serves it
        (``/api/videos/{id}/{name}``, proxied: the browser may not reach the trainer); None
        when it has none or the listing fails."""
        try:
            r = await client.get(f"{self.url}/runs/{quote(run.id, safe='')}/videos")
            videos = VIDEOS.validate_json(r.content) if r.is_success else []
        except (httpx.HTTPError, ValidationError):
            return None
        if not videos or not VIDEO_NAME.fullmatch(videos[0].name):
            return None
        newest = videos[0]
        return {
            "name": newest.name,
            "url": f"/api/videos/{quote(run.id, safe='')}/{newest.name}",
            "step": newest.step,
            "scenario": run.request.scenario,
            "media_type": newest.media_type,
        }

    async def video(self, client: httpx.AsyncClient, run_id: str, name: str) -> httpx.Response:
        """The trainer's answer for one video file."""
        return await client.get(
            f"{self.url}/runs/{quote(run_id, safe='')}/videos/{quote(name, safe='')}"
        )


def merge_sources(
    trainer: list[dict[str, Any]], local: list[dict[str, Any]]
) -> list[dict[str, Any]]:
    """The trainer service's runs, then the local runs that are not one of them (the same run
    directory: ``telldrive up`` points the dashboard's runs dir at the trainer's); the
    directories are dropped from what the page gets."""
    known = {r[DIR_KEY] for r in trainer if DIR_KEY in r}
    runs = trainer + [r for r in local if r.get(DIR_KEY) not in known]
    return [{k: v for k, v in r.items() if k != DIR_KEY} for r in runs]
