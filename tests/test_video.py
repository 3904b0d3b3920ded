"""Episodes you can watch: `eval --record`, `scene --record`, `train --videos` (telldrive.video).

Real highway-env frames (headless), the real encoders (ffmpeg from imageio-ffmpeg, Pillow's
GIF), and the files read back."""

from __future__ import annotations

import json
import os
from pathlib import Path

import imageio.v2 as imageio
import numpy as np
import pytest
from PIL import Image
from typer.testing import CliRunner

from telldrive.cli import app
from telldrive.driving import make_env
from telldrive.evaluation import Recording, evaluate
from telldrive.video import CAPTION_PX, EpisodeVideo, VideoError, check_directory, free_path, prune

runner = CliRunner()
SHORT = {"duration": 4}  # merge: 4 policy steps of 15 simulation steps each


def frames_of(path: Path) -> list[np.ndarray]:
    return [np.asarray(f) for f in imageio.get_reader(path)]


@pytest.mark.slow
def test_eval_record_writes_each_episode_and_changes_no_result(tmp_path: Path) -> None:
    plain = evaluate("merge", "random", 2, seed=3, env_config=SHORT)
    rec = Recording(tmp_path / "videos", "random")
    recorded = evaluate("merge", "random", 2, seed=3, env_config=SHORT, record=rec)
    keys = ("success_rate", "crash_rate", "mean_return", "mean_speed", "mean_delta_ttcp")
    assert {k: plain.as_dict()[k] for k in keys} == {k: recorded.as_dict()[k] for k in keys}
    names = sorted(p.name for p in rec.written)
    assert names == ["random-merge-seed3.mp4", "random-merge-seed4.mp4"]
    env = make_env("merge", SHORT, render_mode="rgb_array")
    env.reset(seed=3)
    h, w = env.render().shape[:2]
    frames = frames_of(rec.written[0])
    # every simulation step is a frame (15 per policy step), then the outcome held for a second
    steps = 4
    assert len(frames) >= steps * 15 + 1
    assert frames[0].shape[0] >= h + CAPTION_PX and frames[0].shape[1] >= w
    # the caption strip under the road is dark with light text; the picture changes over time
    strip = frames[-1][h + 2 : h + CAPTION_PX].astype(int)
    assert strip.mean() < 80 and strip.max() > 180
    assert np.abs(frames[0][:h].astype(int) - frames[steps * 15][:h].astype(int)).sum() > 0
    assert frames[0][:h].mean() > 50  # the grey road, not a black frame


@pytest.mark.slow
def test_gif_when_asked_and_the_caption_names_the_outcome(tmp_path: Path) -> None:
    env = make_env("merge", SHORT, render_mode="rgb_array")
    env.reset(seed=0)
    video = EpisodeVideo.start(env, tmp_path, "x", fmt="gif")
    for _ in range(2):
        video.decided("cruise", "slow_down", 2.5)
        env.step(1)
        video.stepped()
    path = video.close("timeout")
    assert path == tmp_path / "x.gif"
    with Image.open(path) as im:
        assert im.is_animated and im.n_frames >= 3
    # a second video of the same name never overwrites the first
    assert free_path(tmp_path, "x", "gif") == tmp_path / "x-2.gif"


def test_a_directory_that_cannot_be_written_is_refused_before_any_episode(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    with pytest.raises(VideoError, match="cannot write videos to"):
        check_directory(blocker / "videos")
    for command in (["eval", "--episodes", "1"], ["scene"]):
        result = runner.invoke(app, [*command, "--record", str(blocker / "videos")])
        assert result.exit_code == 2
        assert "--record: cannot write videos to" in result.output
        assert "Traceback" not in result.output


def test_prune_keeps_the_newest(tmp_path: Path) -> None:
    for k in range(5):
        f = tmp_path / f"best-step{k:08d}-merge-seed0.mp4"
        f.write_bytes(b"x")
        os.utime(f, ns=(10**18 + k, 10**18 + k))
    (tmp_path / "notes.txt").write_text("kept")
    gone = prune(tmp_path, 2)
    assert len(gone) == 3
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "best-step00000003-merge-seed0.mp4",
        "best-step00000004-merge-seed0.mp4",
        "notes.txt",
    ]


@pytest.mark.slow
def test_scene_record_drives_the_episode_and_prints_the_path(tmp_path: Path) -> None:
    result = runner.invoke(
        app,
        ["scene", "--scenario", "merge", "--seed", "0", "--steps", "2", "--record", str(tmp_path)],
    )
    assert result.exit_code == 0, result.output
    path = tmp_path / "teacher-merge-seed0.mp4"
    assert f"video: {path}" in result.output
    assert len(frames_of(path)) >= 2 * 15 + 1


@pytest.mark.slow
def test_train_videos_records_new_bests_and_keeps_the_newest(tmp_path: Path) -> None:
    out = tmp_path / "run"
    args = ["train", "--scenario", "merge", "--algo", "v-ppo", "--steps", "60"]
    args += ["--rollout-steps", "20", "--batch-size", "10", "--epochs", "1", "--eval-every", "20"]
    args += ["--eval-episodes", "1", "--num-envs", "1", "--no-progress", "--videos", "1"]
    args += ["--out", str(out), "--env-config", str(_short_config(tmp_path))]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    log = [json.loads(x) for x in (out / "log.jsonl").read_text().splitlines()]
    videos = [r for r in log if r["type"] == "video"]
    assert videos, log
    assert sorted(p.name for p in (out / "videos").iterdir()) == [Path(videos[-1]["path"]).name]
    bad = runner.invoke(app, ["train", "--scenario", "merge", "--videos", "-1", "--out", str(out)])
    assert bad.exit_code == 2 and "--videos must be >= 0" in bad.output


def _short_config(tmp_path: Path) -> Path:
    f = tmp_path / "short.json"
    f.write_text(json.dumps(SHORT))
    return f
