"""bench/teacher_loop.py --keep: a loop stopped after a round and continued from its compact
copy in a fresh --runs (another machine) ends as the uninterrupted loop does; a --runs left
mid-round is moved aside, not deleted, and the round runs again from the kept state, driving
again only what its kept drive log does not hold."""

from __future__ import annotations

import argparse
import importlib.util
import json
import shutil
import sys
from pathlib import Path
from typing import Any

BENCH = Path(__file__).resolve().parents[2] / "bench"
CONFIG = "intersection-dense"  # crashes enough in 10 sessions to write memory and keep lessons


def _loop() -> Any:
    sys.path.insert(0, str(BENCH))  # the script imports bench/_report
    spec = importlib.util.spec_from_file_location("bench_teacher_loop", BENCH / "teacher_loop.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _args(runs: Path, keep: Path | None, rounds: int) -> argparse.Namespace:
    return argparse.Namespace(
        rounds=rounds,
        episodes=10,
        validation=4,
        validation_stages=(),
        workers=1,
        eval=4,
        hindsight=False,
        eval_seed=300_000,
        line_steps=(1,),
        teacher="rule",
        runs=str(runs),
        keep=None if keep is None else str(keep),
    )


def _same(result: dict[str, Any]) -> dict[str, Any]:
    """What a resumed loop must reproduce (wall times aside)."""
    rounds = [{k: v for k, v in r.items() if k != "seconds"} for r in result["rounds"]]
    keys = ("off", "lessons", "params", "memory_records")
    return {"rounds": rounds, **{k: result[k] for k in keys}}


def _memories(db: Path) -> list[dict[str, Any]]:
    """Every record as the teacher reads it and eviction ranks it (ids, vectors, outcomes and
    hit counts; not the wall-clock times, which differ between two runs)."""
    from telldrive.memory import MemoryStore, StoreConfig

    store = MemoryStore(StoreConfig(db_path=str(db))).open()
    try:
        items = store.list_memories(None, 1000, 0).items
    finally:
        store.close()
    times = {"created_at", "updated_at", "last_hit_at"}
    return [m.model_dump(exclude=times) for m in items]


def test_a_kept_loop_goes_on_elsewhere_as_if_never_stopped(tmp_path: Path) -> None:
    tl = _loop()
    log: list[str] = []
    full = tl.run_config(CONFIG, _args(tmp_path / "full", None, 2), log.append)
    assert full["memory_records"] > 0 and any(x["status"] == "kept" for x in full["lessons"])

    kept = tmp_path / "kept"
    tl.run_config(CONFIG, _args(tmp_path / "here", kept, 1), log.append)
    names = sorted(p.name for p in (kept / CONFIG).iterdir())
    assert names == sorted([*tl.KEPT, "drives.jsonl"])
    shutil.copytree(kept, tmp_path / "kept-round1")
    dump = json.loads((kept / CONFIG / "memory.json").read_text())
    assert dump["memories"] and all(len(m["z"]) > 0 for m in dump["memories"])

    there = tmp_path / "there"  # a fresh machine: only the kept copy came with the repository
    resumed = tl.run_config(CONFIG, _args(there, kept, 2), log.append)
    assert any(f"restored from {kept / CONFIG}" in x for x in log)
    assert _same(resumed) == _same(full)
    full_db = tmp_path / "full" / CONFIG / "loop" / "memory.sqlite3"
    assert _memories(there / CONFIG / "loop" / "memory.sqlite3") == _memories(full_db)

    # --runs left mid-round: its memory holds a write the kept round end does not
    from telldrive.memory import MemoryStore, StoreConfig
    from telldrive.schemas import MemoryCreate

    live = there / CONFIG / "loop" / "memory.sqlite3"
    stray = _memories(live)[0]
    store = MemoryStore(StoreConfig(db_path=str(live))).open()
    try:
        z = [v + 0.5 for v in stray["z"]]
        store.add([MemoryCreate(scenario="intersection", z=z, scene_text="s", action="cruise")])
    finally:
        store.close()
    again = tl.run_config(CONFIG, _args(there, kept, 2), log.append)
    aside = there / f"{CONFIG}.interrupted-1"
    assert (
        aside.is_dir()
        and len(_memories(aside / "loop" / "memory.sqlite3")) == len(_memories(full_db)) + 1
    )  # moved aside whole, not deleted
    assert _same(again) == _same(full)
    assert _memories(live) == _memories(full_db)

    # A sitting cut off in round 2, after its drives were logged (and committed with the kept
    # round-1 state): the next, on a fresh machine, runs round 2 again from the kept state and
    # drives none of its validations or its evaluation again, to the same end.
    cut = tmp_path / "kept-round1"
    drives = (kept / CONFIG / "drives.jsonl").read_text()
    (cut / CONFIG / "drives.jsonl").write_text(drives)
    rerun = tl.run_config(CONFIG, _args(tmp_path / "next", cut, 2), log.append)
    assert (cut / CONFIG / "drives.jsonl").read_text() == drives  # nothing new was driven
    assert _same(rerun) == _same(full)


def test_the_check_on_fresh_seeds_drives_the_kept_teacher_and_the_loop_off(
    tmp_path: Path, monkeypatch: Any
) -> None:
    """bench/teacher_loop_check.py: before a round is kept it drives the loop off alone; once
    one is, the teacher as the kept state holds it, paired on the same fresh seeds with the
    loop off, whose episodes it does not drive again (resumable from --log)."""
    tl = _loop()
    spec = importlib.util.spec_from_file_location(
        "bench_loop_check", BENCH / "teacher_loop_check.py"
    )
    assert spec is not None and spec.loader is not None
    check = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(check)
    kept, log, out = tmp_path / "kept", tmp_path / "check.jsonl", tmp_path / "check.md"
    argv = ["x", "--state", str(kept), "--config", CONFIG, "--teacher", "rule"]
    argv += ["--seeds", "330000", "--episodes", "6", "--log", str(log), "--out", str(out)]
    monkeypatch.setattr(sys, "argv", argv)
    check.main()
    assert "only the loop off was driven" in out.read_text()
    assert len(log.read_text().splitlines()) == 6

    tl.run_config(CONFIG, _args(tmp_path / "runs", kept, 1), lambda s: None)
    monkeypatch.setattr(sys, "argv", [*argv, "--workers", "2"])  # the same outcomes as one
    check.main()
    text = out.read_text()
    assert "| loop off |" in text and "| closed loop (round1) |" in text
    assert "for 6 episodes" in text  # the loop off's 6 came from the log
    rows = [json.loads(x) for x in log.read_text().splitlines()]
    closed = [r for r in rows if r["teacher"] != "off"]
    assert len(closed) == 6 and closed[0]["teacher"].startswith("round1-")

    from telldrive.teachers.loop import LoopConfig, TeacherLoop, drive

    _, env_config = tl.CONFIGS[CONFIG]
    loop = TeacherLoop(
        LoopConfig(scenario="intersection", env_config=env_config),
        tmp_path / "runs" / CONFIG / "loop",
    )
    try:
        again = drive(loop.teacher(), "intersection", range(330000, 330006), env_config)
    finally:
        loop.close()
    assert [r["outcome"] for r in closed] == [check.letter(o) for o in again]
