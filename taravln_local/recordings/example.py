"""A generated recording to try ``prepare`` on, and the video writer the tests make their files with.

``python -m taravln_local.recordings.example DIR`` writes, into ``DIR``:

- ``greenhouse_walk.mp4`` -- a 30 fps, 1280x720 H.264 "recording" of the demo set's ``greenhouse_1``
  walk (drawn by :mod:`taravln_local.data.render`: the robot waits, turns left, walks 5 m to the orange
  sprayer and stops in front of it), 7 s long: the decision loop reads up to ``int(STOP start)'8`` = ``6'8``;
- ``labels.jsonl`` -- its labels entry (``episode_id`` ``greenhouse_1``, the demo's instruction, labels
  and length);
- ``responses.json`` -- replay answers of a perfect agent for it (``--model replay``: SR 1, NE 0).

Then (docs/prepare.md)::

    python -m taravln_local.eval prepare --videos DIR --labels DIR/labels.jsonl --output_path DIR/dataset
    python -m taravln_local.eval run --dataset DIR/dataset --output_path DIR/out --model replay \\
        --model_args responses=DIR/responses.json

:func:`write_video` writes any frames at any presentation times (constant or variable frame rate, a
display rotation) with PyAV -- the same library ``prepare`` decodes with.
"""

from __future__ import annotations

import argparse
import json
import sys
from fractions import Fraction
from pathlib import Path
from typing import Callable, Sequence

from PIL import Image

from taravln_local.data import render
from taravln_local.data.demo import _BY_ID, _segments, demo_labels, demo_world, oracle_responses
from taravln_local.data.episode import first_stop_start
from taravln_local.errors import UsageError
from taravln_local.recordings.frames import import_av
from taravln_local.timecode import longest_horizon

EPISODE = "greenhouse_1"
VIDEO_NAME = "greenhouse_walk.mp4"


def write_video(path: Path, times: Sequence[Fraction | float], draw: Callable[[int, Fraction], Image.Image], *,
                size: tuple[int, int] = (64, 36), codec: str = "libx264", rate: int = 30,
                time_base: Fraction | None = None, rotation: int = 0, options: dict[str, str] | None = None) -> Path:
    """Encode ``draw(i, t)`` (a PIL image of ``size``) as frame ``i`` shown from time ``t`` (seconds).

    ``time_base`` (default ``1/rate``) must express every ``t`` exactly -- ``Fraction(1, 1000)`` for
    millisecond timestamps of a variable-frame-rate file. ``rotation`` is the display matrix (degrees
    counter-clockwise, as phones write it for portrait clips).
    """
    av = import_av()
    time_base = time_base or Fraction(1, rate)
    with av.open(str(path), "w") as out:
        stream = out.add_stream(codec, rate=rate, options=options or {})
        stream.width, stream.height = size
        stream.pix_fmt = "yuv420p"
        stream.codec_context.time_base = time_base
        if rotation:
            stream.set_display_rotation(rotation)
        for i, t in enumerate(times):
            frame = av.VideoFrame.from_image(draw(i, Fraction(t)).convert("RGB"))
            pts = Fraction(t) / time_base
            if pts.denominator != 1:
                raise ValueError(f"time {t} is not a multiple of the time base {time_base}")
            frame.pts, frame.time_base = int(pts), time_base
            for packet in stream.encode(frame):
                out.mux(packet)
        for packet in stream.encode():
            out.mux(packet)
    return Path(path)


def example_entry() -> dict:
    """The labels entry of the example episode (the demo's ``greenhouse_1``)."""
    ep = _BY_ID[EPISODE]
    return {"episode_id": EPISODE, "video": VIDEO_NAME, "instruction": ep.instruction, "length": ep.length,
            "label": demo_labels(ep)}


def example_responses() -> dict:
    """Replay answers of a perfect agent for the example episode (the demo set's oracle)."""
    ep = _BY_ID[EPISODE]
    return {EPISODE: oracle_responses(ep, _segments(demo_labels(ep)))}


def write_example(folder: Path, fps: int = 30, size: tuple[int, int] = (1280, 720)) -> dict[str, Path]:
    """Write the example video, its labels file and its replay answers into ``folder``."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    entry = example_entry()
    world = demo_world(_BY_ID[EPISODE])
    sst = first_stop_start(_segments(entry["label"]))
    assert sst is not None  # the demo's labels end in [STOP]
    end = Fraction(longest_horizon(sst)[-1].seconds + 1)  # the last frame any variant reads, 6'8
    times = [Fraction(i, fps) for i in range(int(end * fps))]

    def draw(i: int, t: Fraction) -> Image.Image:
        return render.draw_frame(world, world.pose_at(float(t)), float(t)).resize(size, Image.Resampling.BILINEAR)

    video = write_video(folder / VIDEO_NAME, times, draw, size=size, rate=fps)
    labels = folder / "labels.jsonl"
    labels.write_text(json.dumps(entry, ensure_ascii=False) + "\n", encoding="utf-8")
    responses = folder / "responses.json"
    responses.write_text(json.dumps(example_responses(), indent=1, ensure_ascii=False), encoding="utf-8")
    return {"video": video, "labels": labels, "responses": responses}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m taravln_local.recordings.example",
                                     description="write a generated recording, its labels and replay answers")
    parser.add_argument("folder")
    parser.add_argument("--fps", type=int, default=30)
    ns = parser.parse_args(argv)
    try:
        paths = write_example(Path(ns.folder), fps=ns.fps)
    except UsageError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    for what, path in paths.items():
        print(f"{what}: {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
