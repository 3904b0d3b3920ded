"""Episodes you can watch: highway-env's own frames, a caption under each, one file per episode.

Frames come from highway-env's renderer (``render_mode="rgb_array"``, headless), including the
intermediate simulation steps of each policy step: the recorder plugs into the env as
highway-env's video-recorder hook (``_record_video_wrapper._capture_frame``), the way
gymnasium's ``RecordVideo`` does, so a video runs at real time (``simulation_frequency``
frames per simulated second). Under each frame a caption reads the step, the action taken, the
teacher's advice (where there is one), the lowest TTCP of the step's Scene, and at the end the
episode's outcome.

Encoding: MP4 (H.264) through imageio with the ffmpeg binary that the ``imageio-ffmpeg``
package ships (``pip install 'telldrive[video]'``); without it, an animated GIF through Pillow,
with a one-line note. ``check_directory`` refuses a directory that cannot be written before any
episode runs; ``prune`` keeps the newest videos of a directory.
"""

from __future__ import annotations

import math
import os
import sys
import tempfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "VIDEO_SUFFIXES",
    "EpisodeVideo",
    "VideoError",
    "caption_lines",
    "check_directory",
    "encoder",
    "prune",
]

VIDEO_SUFFIXES = (".mp4", ".gif")
CAPTION_PX = 44  # two lines of text under the frame
GIF_MAX_FPS = 10  # a GIF keeps every k-th frame: GIF frame delays are in 1/100 s, and size


def headless() -> None:
    """pygame without a display or sound card (highway-env's renderer). SDL's ``offscreen``
    video driver, not ``dummy``: with ``dummy`` highway-env's viewer draws nothing (black
    frames), so a ``dummy`` setting is replaced, with a note; any other setting stays."""
    if os.environ.get("SDL_VIDEODRIVER") == "dummy":
        print(
            "note: SDL_VIDEODRIVER=dummy makes highway-env draw black frames; recording with "
            "SDL_VIDEODRIVER=offscreen",
            file=sys.stderr,
        )
        os.environ["SDL_VIDEODRIVER"] = "offscreen"
    os.environ.setdefault("SDL_VIDEODRIVER", "offscreen")
    os.environ.setdefault("SDL_AUDIODRIVER", "dummy")


class VideoError(ValueError):
    """A video cannot be written (directory, encoder); the message says what and where."""


def check_directory(path: str | os.PathLike[str]) -> Path:
    """``path`` created if missing, and proven writable by writing a file there; else
    ``VideoError`` naming it and the cause."""
    p = Path(path)
    try:
        p.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=p, prefix=".write-test-"):
            pass
    except OSError as exc:
        raise VideoError(f"cannot write videos to {str(p)!r}: {exc.strerror or exc}") from exc
    return p


def encoder() -> str:
    """``"mp4"`` when imageio and its ffmpeg binary are installed, else ``"gif"``."""
    try:
        import imageio.v2  # noqa: F401
        import imageio_ffmpeg

        imageio_ffmpeg.get_ffmpeg_exe()
    except Exception:  # ImportError, or the package without its binary
        return "gif"
    return "mp4"


_warned_gif = False


def _note_gif() -> None:
    global _warned_gif
    if not _warned_gif:
        print(
            "note: imageio-ffmpeg is not installed, writing GIF instead of MP4 "
            "(pip install 'telldrive[video]')",
            file=sys.stderr,
        )
        _warned_gif = True


def free_path(directory: Path, name: str, suffix: str) -> Path:
    """``directory/name.suffix``, or ``name-2``, ``name-3``, ...: never an existing file."""
    path, k = directory / f"{name}.{suffix}", 1
    while path.exists():
        k += 1
        path = directory / f"{name}-{k}.{suffix}"
    return path


def prune(directory: str | os.PathLike[str], keep: int) -> list[Path]:
    """Delete all but the ``keep`` newest videos (by modification time) directly in
    ``directory``; returns the deleted paths."""
    if keep < 0:
        raise ValueError(f"keep must be >= 0, got {keep}")
    d = Path(directory)
    if not d.is_dir():
        return []
    videos = sorted(
        (p for p in d.iterdir() if p.is_file() and p.suffix in VIDEO_SUFFIXES),
        key=lambda p: (p.stat().st_mtime_ns, p.name),
        reverse=True,
    )
    gone = videos[keep:]
    for p in gone:
        p.unlink(missing_ok=True)
    return gone


def caption_lines(
    step: int,
    action: str | None,
    advice: str | None,
    tau_min: float | None,
    outcome: str | None = None,
) -> tuple[str, str]:
    """The two caption lines of a frame."""
    ttcp = "-" if tau_min is None or not math.isfinite(tau_min) else f"{tau_min:.1f} s"
    first = f"step {step}   action {action or '-'}"
    if advice is not None:
        first += f"   teacher {advice}"
    second = f"lowest TTCP {ttcp}"
    if outcome is not None:
        second += f"   outcome: {outcome}"
    return first, second


_font: Any = None


def _caption_font() -> Any:
    global _font
    if _font is None:
        from PIL import ImageFont

        try:
            _font = ImageFont.load_default(size=15)
        except TypeError:  # Pillow without FreeType: the fixed bitmap font
            _font = ImageFont.load_default()
    return _font


def _padded(height: int) -> int:
    return -(-height // 16) * 16  # H.264 macro blocks: no resize by the encoder


def with_caption(frame: np.ndarray, lines: tuple[str, ...]) -> np.ndarray:
    """``frame`` (H, W, 3 uint8) with a dark strip of ``lines`` under it; both sides padded
    to multiples of 16 pixels."""
    from PIL import Image, ImageDraw

    h, w = frame.shape[:2]
    out_h, out_w = _padded(h + CAPTION_PX), _padded(w)
    canvas = Image.new("RGB", (out_w, out_h), (20, 20, 20))
    canvas.paste(Image.fromarray(np.ascontiguousarray(frame[:, :, :3])), (0, 0))
    draw = ImageDraw.Draw(canvas)
    for k, line in enumerate(lines):
        draw.text((8, h + 4 + 19 * k), line, fill=(235, 235, 235), font=_caption_font())
    return np.asarray(canvas)


def write_video(path: Path, frames: list[np.ndarray], fps: float) -> Path:
    """``frames`` to ``path`` (its suffix picks MP4 or GIF); returns the path written."""
    if not frames:
        raise VideoError("no frames to write")
    tmp = path.with_name(f".{path.name}.part{path.suffix}")
    try:
        if path.suffix == ".mp4":
            import imageio.v2 as imageio

            writer: Any = imageio.get_writer(
                tmp, fps=fps, codec="libx264", macro_block_size=16, quality=6
            )
            with writer:
                for f in frames:
                    writer.append_data(f)
        else:
            from PIL import Image

            step = max(1, math.ceil(fps / GIF_MAX_FPS))
            kept = frames[::step]
            if kept[-1] is not frames[-1]:
                kept.append(frames[-1])
            images = [Image.fromarray(f) for f in kept]
            images[0].save(
                tmp,
                save_all=True,
                append_images=images[1:],
                duration=max(20, round(1000 * step / fps)),
                loop=0,
                format="GIF",
            )
        os.replace(tmp, path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise VideoError(f"cannot write {str(path)!r}: {exc}") from exc
    return path


class _FrameHook:
    """highway-env's video-recorder hook: it calls ``_capture_frame`` at every intermediate
    simulation step once the env has been rendered."""

    def __init__(self, capture: Callable[[], None]) -> None:
        self._capture_frame = capture


@dataclass
class EpisodeVideo:
    """One episode's video. Create it after ``env.reset()``, call ``decided`` before each
    ``env.step`` and ``stepped`` after it, then ``close`` with the outcome.

    ``env`` must have been made with ``render_mode="rgb_array"``."""

    env: Any
    path: Path
    fps: float
    frames: list[np.ndarray] = field(default_factory=list)
    _lines: tuple[str, str] = ("step 0", "")
    _step: int = 0

    def __post_init__(self) -> None:
        headless()
        raw = self.env.unwrapped
        if getattr(self.env, "render_mode", None) != "rgb_array":
            raise VideoError("recording needs an env made with render_mode='rgb_array'")
        self._raw = raw
        raw._record_video_wrapper = _FrameHook(self._capture)
        self._lines = caption_lines(0, None, None, None)
        self._capture()

    @classmethod
    def start(cls, env: Any, directory: Path, name: str, fmt: str | None = None) -> EpisodeVideo:
        fmt = fmt or encoder()
        if fmt == "gif":
            _note_gif()
        fps = float(env.unwrapped.config["simulation_frequency"])
        return cls(env, free_path(directory, name, fmt), fps)

    def _capture(self) -> None:
        frame = self.env.render()
        if frame is not None:
            self.frames.append(with_caption(frame, self._lines))

    def decided(self, action: str, advice: str | None, tau_min: float | None) -> None:
        """The caption of the frames of the policy step about to run."""
        self._lines = caption_lines(self._step, action, advice, tau_min)

    def stepped(self) -> None:
        """The frame at the end of a policy step (the intermediate ones came through the
        hook)."""
        self._step += 1
        self._capture()

    def close(self, outcome: str) -> Path:
        """Hold the last frame for a second with the outcome, write the file, unhook."""
        self._raw._record_video_wrapper = None
        last = self.frames[-1] if self.frames else None
        if last is not None:
            first, second = self._lines
            frame = self.env.render()
            lines = (first, f"{second}   outcome: {outcome}")
            held = with_caption(frame, lines) if frame is not None else last
            self.frames.extend([held] * max(1, int(self.fps)))
        return write_video(self.path, self.frames, self.fps)
