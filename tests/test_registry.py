"""The model registry: versions, an atomic pointer with history, rollback, announcements."""

from __future__ import annotations

import json
import threading
from pathlib import Path

import pytest

from telldrive import registry
from telldrive.testing import RedisServer
from tests.services.student.helpers import make_checkpoint


@pytest.fixture
def ckpt(tmp_path: Path) -> Path:
    return make_checkpoint(tmp_path / "ckpt", "merge")


def test_publish_copies_into_the_next_version_and_moves_the_pointer(
    tmp_path: Path, ckpt: Path
) -> None:
    root = tmp_path / "reg"
    assert registry.current(root, "merge") is None and registry.versions(root, "merge") == []
    first = registry.publish(ckpt, root, "merge")
    second = registry.publish(ckpt, root, "merge")
    assert (first.version, second.version, second.previous) == (1, 2, 1)
    assert registry.versions(root, "merge") == [1, 2]
    assert registry.current(root, "merge") == second
    v2 = registry.version_dir(root, "merge", 2)
    assert (v2 / "model.safetensors").read_bytes() == (ckpt / "model.safetensors").read_bytes()
    golden = json.loads((v2 / "golden.json").read_text())
    assert len(golden["logits"]) == 5
    leftovers = [p.name for p in (root / "merge").iterdir() if p.name.startswith(".staging")]
    assert leftovers == [] and not list((root / "merge").glob("*.tmp"))


def test_rollback_walks_back_through_the_history(tmp_path: Path, ckpt: Path) -> None:
    root = tmp_path / "reg"
    for _ in range(3):
        registry.publish(ckpt, root, "merge")
    assert registry.rollback(root, "merge").version == 2
    assert registry.rollback(root, "merge").version == 1
    with pytest.raises(registry.RegistryError, match="no version before v1"):
        registry.rollback(root, "merge")
    assert registry.set_current(root, "merge", 3).history == (1,)
    with pytest.raises(registry.RegistryError, match="no version 9"):
        registry.set_current(root, "merge", 9)


def test_publish_refuses_a_checkpoint_for_another_scenario_or_none(
    tmp_path: Path, ckpt: Path
) -> None:
    root = tmp_path / "reg"
    with pytest.raises(registry.RegistryError, match="not 'highway'"):
        registry.publish(ckpt, root, "highway")
    with pytest.raises(registry.RegistryError, match="missing"):
        registry.publish(tmp_path / "nothing", root, "merge")
    with pytest.raises(registry.RegistryError, match="unknown scenario"):
        registry.publish(ckpt, root, "roundabout")
    assert registry.versions(root, "highway") == [] and registry.current(root, "merge") is None


def test_concurrent_publishers_get_distinct_versions_and_lose_no_history(
    tmp_path: Path, ckpt: Path
) -> None:
    root = tmp_path / "reg"
    results: list[int] = []
    threads = [
        threading.Thread(
            target=lambda: results.append(registry.publish(ckpt, root, "merge").version)
        )
        for _ in range(6)
    ]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert sorted(results) == [1, 2, 3, 4, 5, 6]
    pointer = registry.current(root, "merge")
    assert pointer is not None
    assert sorted([*pointer.history, pointer.version]) == [1, 2, 3, 4, 5, 6]


def test_publish_announces_on_redis(tmp_path: Path, ckpt: Path) -> None:
    import redis

    server = RedisServer(tmp_path)
    url = server.url
    try:
        sub = redis.Redis.from_url(url).pubsub()
        sub.subscribe(registry.CHANNEL)
        assert sub.get_message(timeout=2)["type"] == "subscribe"  # type: ignore[index]
        registry.publish(ckpt, tmp_path / "reg", "merge", redis_url=url)
        message = sub.get_message(timeout=5)
        assert message is not None
        assert json.loads(message["data"]) == {
            "scenario": "merge",
            "version": 1,
            "event": "publish",
        }
        sub.close()
    finally:
        server.stop()
    with pytest.raises(registry.AnnounceError) as err:  # redis gone: the pointer still moved
        registry.publish(ckpt, tmp_path / "reg", "merge", redis_url=url)
    assert err.value.pointer.version == 2
    assert registry.current(tmp_path / "reg", "merge") == err.value.pointer


def test_publish_command_prints_the_version_or_one_error_line(tmp_path: Path, ckpt: Path) -> None:
    from typer.testing import CliRunner

    from telldrive.cli import app

    runner = CliRunner()
    reg = str(tmp_path / "reg")
    ok = runner.invoke(app, ["publish", str(ckpt), "--scenario", "merge", "--registry", reg])
    assert ok.exit_code == 0 and "published merge v1" in ok.output
    again = runner.invoke(app, ["publish", str(ckpt), "--scenario", "merge", "--registry", reg])
    assert "published merge v2 (was v1)" in again.output
    bad = runner.invoke(app, ["publish", str(ckpt), "--scenario", "highway", "--registry", reg])
    assert bad.exit_code == 2 and "not 'highway'" in bad.output
    assert "Traceback" not in bad.output


def test_only_if_better_never_replaces_a_better_served_version(tmp_path: Path, ckpt: Path) -> None:
    root = tmp_path / "reg"
    Score = registry.Score
    first = registry.publish(ckpt, root, "merge", score=Score(0.6, 2.0), only_if_better=True)
    assert first.version == 1 and first.score == Score(0.6, 2.0)
    for worse in (Score(0.4, 9.0), Score(0.6, 1.0)):  # lower success; same success, lower return
        with pytest.raises(registry.NotBetter, match=r"v1 scores better") as err:
            registry.publish(ckpt, root, "merge", score=worse, only_if_better=True)
        assert err.value.served == first
    assert registry.versions(root, "merge") == [1] and registry.current(root, "merge") == first
    assert not [p for p in (root / "merge").iterdir() if p.name.startswith(".staging")]
    tie = registry.publish(ckpt, root, "merge", score=Score(0.6, 2.0), only_if_better=True)
    better = registry.publish(ckpt, root, "merge", score=Score(0.8), only_if_better=True)
    assert (tie.version, better.version) == (2, 3)
    assert registry.current(root, "merge") == better  # the score is in the pointer file
    assert registry.rollback(root, "merge").score == Score(0.6, 2.0)  # the version's own score
    recorded = json.loads((registry.version_dir(root, "merge", 3) / "publish.json").read_text())
    assert recorded["score"] == {"success_rate": 0.8, "mean_return": None}


def test_a_version_published_by_hand_without_a_score_is_not_replaced_automatically(
    tmp_path: Path, ckpt: Path
) -> None:
    from typer.testing import CliRunner

    from telldrive.cli import app

    root = tmp_path / "reg"
    registry.publish(ckpt, root, "merge", score=registry.Score(0.9, 5.0))
    manual = registry.publish(ckpt, root, "merge")  # by hand, no score: still published
    assert manual.version == 2 and manual.score is None
    with pytest.raises(registry.NotBetter, match="without a recorded score"):
        registry.publish(ckpt, root, "merge", score=registry.Score(1.0), only_if_better=True)
    with pytest.raises(registry.RegistryError, match="needs the checkpoint's score"):
        registry.publish(ckpt, root, "merge", only_if_better=True)
    runner = CliRunner()
    args = ["publish", str(ckpt), "--scenario", "merge", "--registry", str(root)]
    ok = runner.invoke(app, [*args, "--success-rate", "0.5", "--mean-return", "1.5"])
    assert ok.exit_code == 0 and "published merge v3 (was v2)" in ok.output  # by hand: always
    assert registry.current(root, "merge").score == registry.Score(0.5, 1.5)  # type: ignore[union-attr]
    bad = runner.invoke(app, [*args, "--success-rate", "1.5"])
    assert bad.exit_code == 2 and "success_rate must be in [0, 1]" in bad.output
