"""Training curves: from the trainer service (GET /runs, /runs/{id}) and from local log.jsonl.

The trainer's run documents carry the run's ``out`` folder and its latest records
(``progress.latest_train``, ``latest_eval``); see TrainerRuns for what is read from them.

Both sources give records shaped like the trainer's log: ``{"type": "train", "step", "ep_return",
"ep_success", "kl_to_teacher", "teacher_coverage", "lagrange_multiplier"}`` and ``{"type": "eval",
"step", "success_rate", "mean_return", "mean_speed"}``. Anything else is skipped: a source whose
JSON does not look like that shows nothing rather than failing the page.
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

TRAIN_KEYS = ("ep_return", "ep_success", "kl_to_teacher", "teacher_coverage", "lagrange_multiplier")
EVAL_KEYS = ("success_rate", "mean_return", "mean_speed")
#: Keys under which a trainer's run document may hold its log records.
RECORD_KEYS = ("records", "log", "history", "metrics", "points")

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


def _run_ids(listing: Any) -> list[str]:
    items = listing.get("runs") if isinstance(listing, dict) else listing
    if not isinstance(items, list):
        return []
    ids = []
    for item in items:
        if isinstance(item, str | int) and not isinstance(item, bool):
            ids.append(str(item))
        elif isinstance(item, dict):
            for key in ("id", "run_id", "name"):
                if isinstance(item.get(key), str | int):
                    ids.append(str(item[key]))
                    break
    return ids


def _records(doc: Any) -> list[Any]:
    """Log records from a run document, whatever its likely shape."""
    if isinstance(doc, list):
        return doc
    if not isinstance(doc, dict):
        return []
    for key in RECORD_KEYS:
        if isinstance(doc.get(key), list):
            return list(doc[key])
    out: list[Any] = []
    for kind in ("train", "eval"):
        if isinstance(doc.get(kind), list):
            out += [{"type": kind, **r} for r in doc[kind] if isinstance(r, dict)]
    return out


def _read_log(path: Path) -> list[Any]:
    records = []
    with path.open(encoding="utf-8", errors="replace") as f:
        for line in f:
            try:
                records.append(json.loads(line))
            except ValueError:
                continue  # a line being written, or garbage
    return records


class TrainerRuns:
    """Runs known to the trainer service (GET /runs, GET /runs/{id}).

    A run document's curves come from, in order: log records inside it; its ``out`` folder's
    log.jsonl when that is readable here (the trainer on this machine); else its
    ``progress.latest_train`` / ``latest_eval``, collected poll after poll.
    """

    def __init__(self, url: str, max_runs: int, max_points: int) -> None:
        self.url = url
        self.max_runs = max_runs
        self.max_points = max_points
        self._logs: dict[Path, tuple[tuple[int, int], list[Any]]] = {}
        self._seen: dict[str, dict[tuple[str, float], dict[str, Any]]] = {}

    def _out_log(self, out: Any) -> list[Any]:
        if not isinstance(out, str) or not out:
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

    def _progress(self, run_id: str, doc: dict[str, Any]) -> list[Any]:
        progress = doc.get("progress")
        if not isinstance(progress, dict):
            return []
        seen = self._seen.setdefault(run_id, {})
        for kind in ("train", "eval"):
            rec = progress.get(f"latest_{kind}")
            step = _number(rec.get("step")) if isinstance(rec, dict) else None
            if isinstance(rec, dict) and step is not None:
                seen[(kind, step)] = {**rec, "type": kind}
        return [seen[k] for k in sorted(seen, key=lambda k: k[1])]

    def records(self, run_id: str, doc: Any) -> list[Any]:
        found = _records(doc)
        if not found and isinstance(doc, dict):
            found = self._out_log(doc.get("out")) or self._progress(run_id, doc)
        return found

    async def runs(self, client: httpx.AsyncClient) -> list[dict[str, Any]]:
        """Raises httpx.HTTPError or ValueError when the trainer or its listing is unreadable."""
        listing = await client.get(f"{self.url}/runs")
        listing.raise_for_status()
        ids = _run_ids(listing.json())[-self.max_runs :]
        docs = await asyncio.gather(
            *(client.get(f"{self.url}/runs/{quote(i, safe='')}") for i in ids),
            return_exceptions=True,
        )
        out = []
        for run_id, r in zip(ids, docs, strict=True):
            if not isinstance(r, httpx.Response) or not r.is_success:
                continue
            try:
                doc = r.json()
            except ValueError:
                continue
            found = await asyncio.to_thread(self.records, run_id, doc)
            run: dict[str, Any] = {
                "id": run_id,
                "source": "trainer",
                **curves(found, self.max_points),
            }
            out_dir = doc.get("out") if isinstance(doc, dict) else None
            if isinstance(out_dir, str) and out_dir:
                run[DIR_KEY] = str(Path(out_dir).resolve())
            if _has_points(run):
                run["video"] = await self.latest_video(client, run_id, doc)
                out.append(run)
        return out

    async def latest_video(
        self, client: httpx.AsyncClient, run_id: str, doc: Any
    ) -> dict[str, Any] | None:
        """The run's newest video (GET /runs/{id}/videos) as the dashboard serves it
        (``/api/videos/{id}/{name}``, proxied: the browser may not reach the trainer); None
        when it has none or the listing fails."""
        try:
            r = await client.get(f"{self.url}/runs/{quote(run_id, safe='')}/videos")
            listing = r.json() if r.is_success else []
        except (httpx.HTTPError, ValueError):
            return None
        if not isinstance(listing, list) or not listing or not isinstance(listing[0], dict):
            return None
        newest = listing[0]
        name = newest.get("name")
        if not isinstance(name, str) or not VIDEO_NAME.fullmatch(name):
            return None
        request = doc.get("request") if isinstance(doc, dict) else None
        scenario = request.get("scenario") if isinstance(request, dict) else None
        return {
            "name": name,
            "url": f"/api/videos/{quote(run_id, safe='')}/{name}",
            "step": _number(newest.get("step")),
            "scenario": scenario if isinstance(scenario, str) else None,
            "media_type": "image/gif" if name.endswith(".gif") else "video/mp4",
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
