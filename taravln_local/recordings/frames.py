"""The picture a player shows every 0.2 s of a video, chosen by presentation timestamp.

The authors resampled each recording to 30 fps and kept every 6th frame; a frame count only gives 0.2 s
steps at exactly 30 fps. Here each grid time is matched against the frames' presentation timestamps
(``pts * time_base``, exact fractions, no float ever compared), so 25, 30 and 60 fps and variable-frame-rate
files all give the same grid:

- **time 0** is the first picture the decoder gives (the earliest presentation time);
- at grid time ``t = k * 0.2`` the frame taken is **the one on screen at t: the last frame with
  presentation time <= t** -- what moviepy's ``get_frame(t)``, and so the authors' resampling, returns;
- the grid runs **while t < the video's end**, the end being the last frame's presentation time plus
  its duration: the authors' ``index < n_frames`` at 30 fps. A last partial step is included when a
  frame is still shown at its start (a 3.1 s video gives ``0'0 .. 3'0``, 16 frames; a 3.0 s one
  ``0'0 .. 2'8``, 15): ``ceil(end / 0.2)`` frames;
- the picture is turned upright from the stream's display matrix (phone videos) and stretched by the
  sample aspect ratio (anamorphic files), as a player would, before :mod:`.fit` boxes it.

A frame whose timestamp does not increase (a duplicate, a broken stream) is dropped and counted.
Every frame is decoded (the pictures depend on each other); only the ones kept are converted to RGB.

    >>> summary = sample_video(Path("walk.mp4"), lambda t, image: image.save(f"frame_{t}.jpg"))
    >>> summary.end_s, summary.grid_frames
    (5.2, 26)

PyAV is the ``video`` extra; it is imported on first use, so importing this module needs none of it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import Any, Callable

from PIL import Image

from taravln_local.data.safe_files import Refused, require_regular
from taravln_local.errors import UsageError
from taravln_local.timecode import STEP_TENTHS, Timecode

STEP = Fraction(STEP_TENTHS, 10)  # 0.2 s, exactly
EXTRA = "video"  # pyproject.toml: taravln_local[video] = PyAV


class VideoError(Exception):
    """A video we cannot sample; ``str()`` is one line (the episode is skipped, the others go on)."""


def import_av() -> Any:
    """The ``av`` module, or a one-line :class:`UsageError` naming the extra to install."""
    try:
        import av
    except ImportError:
        raise UsageError(f"prepare decodes videos with PyAV, which is not installed: "
                         f"pip install 'taravln_local[{EXTRA}]' (or pip install av)") from None
    return av


def grid_time(k: int) -> Timecode:
    """The ``k``-th point of the 0.2 s grid as the authors name it: ``0'0, 0'2, ..., 1'0, ...``."""
    per_second = 10 // STEP_TENTHS
    return Timecode(k // per_second, (k % per_second) * STEP_TENTHS)


@dataclass
class VideoSummary:
    """What was decoded; goes into the episode's sidecar file."""

    codec: str
    width: int  # the picture as displayed: after rotation and the sample aspect ratio
    height: int
    rotation: int  # degrees counter-clockwise applied to turn the stored picture upright
    frames_decoded: int
    frames_dropped: int  # timestamps that did not increase
    end_s: float  # the last frame's presentation time + its duration, from the first picture
    grid_frames: int  # frames emitted: ceil(end / 0.2)
    first_picture_s: float  # the first picture's time after the file's start (0 for most files)

    def to_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


def _one_line(e: BaseException) -> str:
    text = getattr(e, "strerror", None) or str(e) or type(e).__name__
    return str(text).strip().splitlines()[0]


def display_image(frame: Any, sar: Fraction) -> Image.Image:
    """``frame`` as a player shows it: stretched by the sample aspect ratio, turned by the display matrix."""
    image = frame.to_image()
    if sar != 1:
        image = image.resize((max(1, round(image.width * sar)), image.height), Image.Resampling.BILINEAR)
    turn = _quarter_turns(getattr(frame, "rotation", 0) or 0)
    if turn:
        image = image.transpose({1: Image.Transpose.ROTATE_90, 2: Image.Transpose.ROTATE_180,
                                 3: Image.Transpose.ROTATE_270}[turn])
    return image


def _quarter_turns(degrees: float) -> int:
    """Counter-clockwise quarter turns for a display rotation (the nearest one: phones write multiples of 90)."""
    return round(degrees / 90) % 4


def sample_video(path: Path, emit: Callable[[Timecode, Image.Image], None], step: Fraction = STEP) -> VideoSummary:
    """Call ``emit(time, picture)`` for every grid time of the video at ``path``, in order.

    Raises :class:`VideoError` (one line) for a missing, irregular (FIFO, folder) or unreadable file,
    one without a video stream or without timestamps, or one that fails to decode; ``emit``'s own
    errors pass through.
    """
    av = import_av()
    try:
        require_regular(path)  # a FIFO named walk.mp4 would block the open forever
    except Refused as e:
        raise VideoError(str(e)) from None
    except FileNotFoundError:
        raise VideoError("not found") from None
    except OSError as e:
        raise VideoError(f"unreadable ({_one_line(e)})") from None
    try:
        container = av.open(str(path), metadata_errors="ignore")
    except (av.FFmpegError, OSError, ValueError, UnicodeDecodeError) as e:
        raise VideoError(f"unreadable video ({_one_line(e)})") from None
    with container:
        if not container.streams.video:
            raise VideoError("no video stream (not a video, or the file is cut short)")
        stream = container.streams.video[0]
        stream.thread_type = "AUTO"
        return _sample_stream(av, container, stream, emit, step)


def _sample_stream(av: Any, container: Any, stream: Any, emit: Callable[[Timecode, Image.Image], None],
                   step: Fraction) -> VideoSummary:
    sar = stream.sample_aspect_ratio or stream.codec_context.sample_aspect_ratio or Fraction(1)
    sar = Fraction(sar) if sar > 0 else Fraction(1)
    held = None  # the frame on screen now: (time, frame)
    held_image: Image.Image | None = None
    origin: Fraction | None = None
    previous_gap: Fraction | None = None
    k = decoded = dropped = 0
    shape = (0, 0, 0)

    def emit_held() -> None:
        nonlocal held_image, k, shape
        if held_image is None:
            held_image = display_image(held[1], sar)
            shape = (held_image.width, held_image.height, _quarter_turns(getattr(held[1], "rotation", 0) or 0) * 90)
        emit(grid_time(k), held_image)
        k += 1

    try:
        for frame in container.decode(stream):
            decoded += 1
            pts = frame.pts if frame.pts is not None else frame.best_effort_timestamp
            if pts is None:
                raise VideoError(f"frame {decoded} has no timestamp; re-encode the file (e.g. ffmpeg -i IN OUT.mp4)")
            time_base = frame.time_base or stream.time_base
            now = Fraction(pts) * Fraction(time_base)
            if origin is None:
                origin = now
            now -= origin
            if held is not None and now <= held[0]:
                dropped += 1
                continue
            while held is not None and k * step < now:
                emit_held()
            if held is not None:
                previous_gap = now - held[0]
            held, held_image = (now, frame), None
    except VideoError:
        raise
    except (av.FFmpegError, OSError, ValueError) as e:
        where = f" after {float(held[0]):.2f} s" if held is not None else ""
        raise VideoError(f"damaged video{where} ({_one_line(e)})") from None
    if held is None:
        raise VideoError("the video stream holds no frame")
    end = held[0] + _last_duration(held[1], stream, previous_gap, step)
    while k * step < end:
        emit_held()
    start = container.start_time  # microseconds, the file's start over all streams
    first = float(origin) - start / 1_000_000 if start is not None else 0.0
    return VideoSummary(codec=stream.codec_context.name, width=shape[0], height=shape[1], rotation=shape[2],
                        frames_decoded=decoded, frames_dropped=dropped, end_s=float(end),
                        grid_frames=k, first_picture_s=round(max(first, 0.0), 6))


def _last_duration(frame: Any, stream: Any, previous_gap: Fraction | None, step: Fraction) -> Fraction:
    """How long the last frame stays on screen: its own duration, else the gap before it, else 1/rate."""
    time_base = Fraction(frame.time_base or stream.time_base)
    duration = getattr(frame, "duration", None)
    if duration:
        return Fraction(duration) * time_base
    if previous_gap:
        return previous_gap
    rate = stream.average_rate or stream.guessed_rate
    if rate and rate > 0 and math.isfinite(float(rate)):
        return 1 / Fraction(rate)
    return step
