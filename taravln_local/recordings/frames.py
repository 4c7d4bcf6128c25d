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
  sample aspect ratio (anamorphic files), as a player would; with ``fit`` it is boxed into 640x360
  (:mod:`.fit`) in the same, single resize from the stored pixels.

A frame whose timestamp does not increase (a duplicate, a broken stream) is dropped and counted.
Every frame up to ``until`` is decoded (the pictures depend on each other); only the ones kept are converted to RGB.

Bounds, so that no file costs more than an honest recording of the episode (issue 19: a 17 KB clip
whose last frame had pts 3600 s wrote 18,000 frames; a 16000x16000 JPEG named ``.mp4`` took 3.5 GB
before it was refused; a 255:1 sample aspect ratio was widened to a 16,320 px picture and resized twice):

- ``until``: the grid stops there and decoding at the first frame past it -- ``prepare`` passes the
  longest decision horizon plus a margin (:func:`.checks.sampling_bound`); the summary then says
  ``stopped_at_s`` and ``end_s`` is how far the video is known to go;
- the picture size is checked from the stream header before anything is decoded, and again per frame:
  at most :data:`MAX_PICTURE_PIXELS` stored pixels (8192x4320, DCI 8K), and a displayed aspect ratio
  (width x sample aspect ratio / height) within :data:`MAX_ASPECT`:1 either way; the decoder itself is
  told the pixel bound (``max_pixels``), for a header that says nothing.

    >>> summary = sample_video(Path("walk.mp4"), lambda t, image: image.save(f"frame_{t}.jpg"), fit="letterbox")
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
from taravln_local.recordings.fit import FITS, fit_image
from taravln_local.timecode import STEP_TENTHS, Timecode

STEP = Fraction(STEP_TENTHS, 10)  # 0.2 s, exactly
EXTRA = "video"  # pyproject.toml: taravln_local[video] = PyAV
MAX_PICTURE_PIXELS = 8192 * 4320  # DCI 8K, the largest picture cameras record
MAX_ASPECT = 8  # displayed width:height (or height:width); 32:9 ultra-wide is 3.6, a 360-degree video 2
# the decoder's own bound, a backstop for headers that say nothing: coded sizes are padded, so leave room
DECODER_MAX_PIXELS = 2 * MAX_PICTURE_PIXELS
Emit = Callable[[Timecode, Image.Image], None]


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
    end_s: float  # the last frame's presentation time + its duration, from the first picture (see stopped_at_s)
    grid_frames: int  # frames emitted: ceil(end / 0.2), or up to ``until``
    first_picture_s: float  # the first picture's time after the file's start (0 for most files)
    stopped_at_s: float | None = None  # sampling stopped at ``until``; end_s is then how far the video is known to go

    def to_dict(self) -> dict[str, Any]:
        out = dict(self.__dict__)
        if out["stopped_at_s"] is None:  # the sidecar of a video sampled to its end is as it always was
            del out["stopped_at_s"]
        return out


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
        image = image.transpose(_TURNS[turn])
    return image


def fitted_image(frame: Any, sar: Fraction, fit: str) -> Image.Image:
    """``frame`` upright and boxed into 640x360 by ``fit``, with one resize from the stored pixels: the sample
    aspect ratio is a stretch of that resize, never a picture of its own (255:1 once made one 16,320 px wide)."""
    image = frame.to_image()
    turn = _quarter_turns(getattr(frame, "rotation", 0) or 0)
    if turn:
        image = image.transpose(_TURNS[turn])  # moves pixels, resamples nothing
    if sar == 1:
        return fit_image(image, fit)
    stretch = (1.0, float(sar)) if turn % 2 else (float(sar), 1.0)  # a quarter turn puts the stored x axis upright
    return fit_image(image, fit, stretch=stretch)


_TURNS = {1: Image.Transpose.ROTATE_90, 2: Image.Transpose.ROTATE_180, 3: Image.Transpose.ROTATE_270}


def _quarter_turns(degrees: float) -> int:
    """Counter-clockwise quarter turns for a display rotation (the nearest one: phones write multiples of 90)."""
    return round(degrees / 90) % 4


def displayed_size(width: int, height: int, sar: Fraction, turn: int) -> tuple[int, int]:
    """The size a player shows a ``width`` x ``height`` picture at: widened by ``sar``, then turned."""
    shown = (max(1, round(width * sar)), height)
    return (shown[1], shown[0]) if turn % 2 else shown


def check_picture(width: int, height: int, sar: Fraction, where: str) -> None:
    """:class:`VideoError` (one line) for a picture over :data:`MAX_PICTURE_PIXELS` or beyond
    :data:`MAX_ASPECT`:1 as displayed; an unknown size (0) passes, the frames are checked as decoded."""
    if width * height > MAX_PICTURE_PIXELS:
        raise VideoError(f"{where} {width}x{height} pixels ({width * height:,}), over the bound of "
                         f"{MAX_PICTURE_PIXELS:,} (8192x4320); scale it down first (e.g. ffmpeg -vf scale=1280:-2)")
    if width > 0 and height > 0:
        aspect = width * sar / height
        if not Fraction(1, MAX_ASPECT) <= aspect <= MAX_ASPECT:
            raise VideoError(f"{where} {width}x{height} pixels with a sample aspect ratio of "
                             f"{sar.numerator}:{sar.denominator}: displayed {float(aspect):.3g}:1, beyond "
                             f"{MAX_ASPECT}:1 either way (a broken header?)")


def sample_aspect_ratio(stream: Any) -> Fraction:
    """The stream's sample aspect ratio (container, else codec), 1 when absent or not positive."""
    sar = stream.sample_aspect_ratio or stream.codec_context.sample_aspect_ratio or Fraction(1)
    return Fraction(sar) if sar > 0 else Fraction(1)


def sample_video(path: Path, emit: Emit, step: Fraction = STEP, *, fit: str | None = None,
                 until: Fraction | None = None) -> VideoSummary:
    """Call ``emit(time, picture)`` for every grid time of the video at ``path``, in order, up to ``until``
    (seconds; None: to the end). ``fit`` (one of :data:`.fit.FITS`): pictures come boxed into 640x360
    (:func:`fitted_image`); None: as displayed (:func:`display_image`).

    Raises :class:`VideoError` (one line) for a missing, irregular (FIFO, folder) or unreadable file,
    one without a video stream or without timestamps, a picture out of bounds (see the module
    docstring), or one that fails to decode; ``emit``'s own errors pass through.
    """
    if fit is not None and fit not in FITS:
        raise ValueError(f"fit must be one of {', '.join(FITS)}; got {fit!r}")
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
        sar = sample_aspect_ratio(stream)
        codec = stream.codec_context
        check_picture(codec.width or 0, codec.height or 0, sar, "the stream header says")  # before any decode
        codec.options = {**codec.options, "max_pixels": str(DECODER_MAX_PIXELS)}
        stream.thread_type = "AUTO"
        picture = (lambda frame: display_image(frame, sar)) if fit is None else (
            lambda frame: fitted_image(frame, sar, fit))
        grid = _Grid(emit, step, until, picture)
        return _sample_stream(av, container, stream, grid, sar)


class _EmitFailed(Exception):
    """Carries an exception of ``emit`` past the decode loop's handler (it is the caller's, not the video's)."""

    def __init__(self, error: BaseException):
        self.error = error


class _Grid:
    """The 0.2 s grid over the decoded frames: the frame on screen at each grid time, emitted once converted."""

    def __init__(self, emit: Emit, step: Fraction, until: Fraction | None,
                 picture: Callable[[Any], Image.Image]):
        self.emit, self.step, self.until, self.picture = emit, step, until, picture
        self.k = 0
        self.held: tuple[Fraction, Any] | None = None  # the frame on screen now: (time, frame)
        self._image: Image.Image | None = None
        self.first: Any = None  # the first frame emitted: the summary's size and rotation

    def full(self) -> bool:
        """Every grid time up to ``until`` is emitted."""
        return self.until is not None and self.k * self.step > self.until

    def hold(self, now: Fraction, frame: Any) -> None:
        self.held, self._image = (now, frame), None

    def show_before(self, t: Fraction) -> None:
        """Emit the held frame at every grid time before ``t`` (none past ``until``)."""
        while self.held is not None and self.k * self.step < t and not self.full():
            if self._image is None:
                self._image = self.picture(self.held[1])
                self.first = self.held[1] if self.first is None else self.first
            try:
                self.emit(grid_time(self.k), self._image)
            except Exception as e:
                raise _EmitFailed(e) from e
            self.k += 1


def _frame_time(frame: Any, stream: Any, index: int) -> Fraction:
    pts = frame.pts if frame.pts is not None else frame.best_effort_timestamp
    if pts is None:
        raise VideoError(f"frame {index} has no timestamp; re-encode the file (e.g. ffmpeg -i IN OUT.mp4)")
    return Fraction(pts) * Fraction(frame.time_base or stream.time_base)


def _sample_stream(av: Any, container: Any, stream: Any, grid: _Grid, sar: Fraction) -> VideoSummary:
    origin: Fraction | None = None
    previous_gap: Fraction | None = None
    reached: Fraction | None = None  # the first frame past ``until``: the video goes on at least to there
    decoded = dropped = 0
    try:
        for frame in container.decode(stream):
            decoded += 1
            check_picture(frame.width, frame.height, sar, f"frame {decoded} is")
            now = _frame_time(frame, stream, decoded)
            origin = now if origin is None else origin
            now -= origin
            if grid.held is not None and now <= grid.held[0]:
                dropped += 1
                continue
            grid.show_before(now)
            if grid.full():
                reached = now
                break
            if grid.held is not None:
                previous_gap = now - grid.held[0]
            grid.hold(now, frame)
    except _EmitFailed as e:
        raise e.error from None
    except VideoError:
        raise
    except (av.FFmpegError, OSError, ValueError) as e:
        where = f" after {float(grid.held[0]):.2f} s" if grid.held is not None else ""
        raise VideoError(f"damaged video{where} ({_one_line(e)})") from None
    if grid.held is None:
        raise VideoError("the video stream holds no frame")
    end = reached if reached is not None else grid.held[0] + _last_duration(grid.held[1], stream, previous_gap,
                                                                             grid.step)
    try:
        grid.show_before(end)
    except _EmitFailed as e:
        raise e.error from None
    return _summary(container, stream, grid, sar, decoded, dropped, end, origin)


def _summary(container: Any, stream: Any, grid: _Grid, sar: Fraction, decoded: int, dropped: int, end: Fraction,
             origin: Fraction | None) -> VideoSummary:
    turn = _quarter_turns(getattr(grid.first, "rotation", 0) or 0)
    width, height = displayed_size(grid.first.width, grid.first.height, sar, turn)
    start = container.start_time  # microseconds, the file's start over all streams
    first = float(origin or 0) - start / 1_000_000 if start is not None else 0.0
    stopped = grid.until is not None and grid.k * grid.step < end  # grid times before the end were left out
    return VideoSummary(codec=stream.codec_context.name, width=width, height=height, rotation=turn * 90,
                        frames_decoded=decoded, frames_dropped=dropped, end_s=float(end), grid_frames=grid.k,
                        first_picture_s=round(max(first, 0.0), 6),
                        stopped_at_s=float(grid.until) if stopped else None)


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
