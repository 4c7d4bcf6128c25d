"""The dataset stays inside itself, and a hostile or half-copied one costs an episode, never the run.

Links that leave the dataset root are refused unless ``--follow_links``; only regular files are opened
(a FIFO frame hung the whole run); frames are bounded in bytes, pixels and parser work and decoded once
(a decompression-bomb header printed a traceback, a 12,000 x 12,000 PNG header over bogus data and a
truncated JPEG passed the frame check). Each is one ``[taravln] aborted <episode>: <file>: <why>`` line,
real datasets built by tests/a2a_builders.py, the real CLI.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import struct
import threading
import zlib
from pathlib import Path

import numpy as np
import pytest
from a2a_builders import write_episode
from helpers import read_results, samples_by_id
from PIL import Image

from taravln_local.data.frame_image import MAX_JPEG_SEGMENTS, MAX_PNG_CHUNKS
from taravln_local.data.load import load_episode
from taravln_local.data.validate import check_frame_readable
from taravln_local.errors import EpisodeAborted
from taravln_local.eval.cli import main
from taravln_local.messages import ImagePart

LABELS = [(0.0, 5.0, "[FORWARD]"), (5.0, 9.0, "[STOP]")]
FRAME = "frame_0'4.jpg"  # a frame the decision loop reaches on its third step


def run(ds: Path, out: Path, capsys, *extra: str) -> tuple[dict[str, dict], str]:
    """The real CLI with the Fixed baseline on every frame; the records by episode and stderr."""
    code = main(["run", "--dataset", str(ds), "--output_path", str(out), "--model", "fixed", "--early_stop", "off",
                 "--bertscore", "off", "--progress", "off", *extra])
    err = capsys.readouterr().err
    assert code == 0, err
    assert "Traceback" not in err and "Warning" not in err, err
    return samples_by_id(out), err


def assert_one_line_abort(recs: dict, err: str, eid: str, starts: str) -> dict:
    r = recs[eid]
    assert r["status"] == "aborted", (eid, r["status"])
    assert r["abort_reason"].startswith(starts), r["abort_reason"]
    assert "\n" not in r["abort_reason"]
    assert [ln for ln in err.splitlines() if ln.startswith(f"[taravln] aborted {eid}:")] == \
        [f"[taravln] aborted {r['abort_reason']}"]
    return r


def frame_of(d: Path, name: str = FRAME) -> Path:
    return d / "frames" / name


def png(width: int, height: int, body: bytes = b"\0" * 64, extra_chunks: int = 0) -> bytes:
    """A PNG whose header says ``width x height`` over whatever ``body`` inflates to (CRCs correct)."""
    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0))
            + chunk(b"tEXt", b"") * extra_chunks + chunk(b"IDAT", zlib.compress(body)) + chunk(b"IEND", b""))


def a2a_jpeg(quality: int = 90) -> bytes:
    """A 640 x 360 JPEG like the dataset's (noise, so the entropy data is most of the file)."""
    buf = io.BytesIO()
    Image.fromarray(np.random.default_rng(0).integers(0, 255, (360, 640, 3)).astype("uint8")).save(
        buf, "JPEG", quality=quality)
    return buf.getvalue()


def finishes(fn, *fifos: Path, timeout: float = 10.0):
    """``fn()``'s exception (or None) if it returns within ``timeout``; else release the FIFOs and fail."""
    box: dict = {}

    def target() -> None:
        try:
            fn()
            box["exc"] = None
        except BaseException as exc:  # noqa: BLE001 -- handed to the test
            box["exc"] = exc

    t = threading.Thread(target=target, daemon=True)
    t.start()
    t.join(timeout)
    if t.is_alive():  # the old code blocks in open(): writers let the thread go on and end
        for fifo in fifos:
            with contextlib.suppress(OSError):
                os.close(os.open(fifo, os.O_WRONLY | os.O_NONBLOCK))
        t.join(5)
        pytest.fail(f"blocked for {timeout:.0f} s on a FIFO")
    return box["exc"]


# ------------------------------------------------------------------------------------------- links
@pytest.fixture()
def linked(tmp_path) -> tuple[Path, Path]:
    """farm_1 plain; farm_2..farm_6 each with one thing linked outside the root; the outside files."""
    ds, outside = tmp_path / "ds", tmp_path / "outside"
    outside.mkdir()
    write_episode(ds, "farm_1", LABELS)
    write_episode(outside, "farm_2", LABELS)
    (ds / "farm_2").symlink_to(outside / "farm_2")                                   # the episode folder
    d = write_episode(ds, "farm_3", LABELS)
    (outside / "netrc.json").write_text(json.dumps({"instruction": "machine x password SECRET", "length": 1.0}))
    (d / "info.json").unlink()
    (d / "info.json").symlink_to(outside / "netrc.json")                             # info.json
    d = write_episode(ds, "farm_4", LABELS)
    (outside / "labels.json").write_text((d / "label.json").read_text())
    (d / "label.json").unlink()
    (d / "label.json").symlink_to(outside / "labels.json")                           # label.json
    d = write_episode(ds, "farm_5", LABELS)
    (d / "frames").rename(outside / "frames5")
    (d / "frames").symlink_to(outside / "frames5")                                   # frames/
    d = write_episode(ds, "farm_6", LABELS)
    frame_of(d).rename(outside / "x.jpg")
    frame_of(d).symlink_to(outside / "x.jpg")                                        # one frame
    return ds, outside


def test_links_leaving_the_root_abort_their_episode_naming_the_target(linked, tmp_path, capsys):
    ds, outside = linked
    recs, err = run(ds, tmp_path / "out", capsys)
    assert recs["farm_1"]["status"] == "ok"
    real_ds, real_out = os.path.realpath(ds), os.path.realpath(outside)
    for eid, file, target in (("farm_2", "episode folder", "farm_2"), ("farm_3", "info.json", "netrc.json"),
                              ("farm_4", "label.json", "labels.json"), ("farm_5", "frames/", "frames5"),
                              ("farm_6", f"frames/{FRAME}", "x.jpg")):
        r = assert_one_line_abort(recs, err, eid, f"{eid}: {file}: a link to {real_out}/{target}, "
                                                  f"outside the dataset root {real_ds} (--follow_links follows it)")
        assert r["upstream_exception"] is None  # the authors' open() follows it: nothing would have been raised
    assert "SECRET" not in (tmp_path / "out" / "samples_a2a.jsonl").read_text()
    assert "SECRET" not in (tmp_path / "out" / "results.json").read_text()


def test_follow_links_reads_them(linked, tmp_path, capsys):
    ds, _ = linked
    recs, err = run(ds, tmp_path / "out", capsys, "--follow_links")
    assert {eid: r["status"] for eid, r in recs.items()} == {f"farm_{i}": "ok" for i in range(1, 7)}, err
    assert recs["farm_3"]["before_instruction"] == "machine x password SECRET"
    cfg = read_results(tmp_path / "out")["config"]
    assert cfg["follow_links"] is True


def test_score_refuses_or_follows_the_same_links(linked, tmp_path, capsys):
    """Rescoring a --follow_links run: the same flag keeps its records, without it they abort at load."""
    ds, _ = linked
    run(ds, tmp_path / "out", capsys, "--follow_links")
    for flag, status in (("--follow_links", "ok"), (None, "aborted")):
        out = tmp_path / f"score{flag}"
        assert main(["score", "--dataset", str(ds), "--runs", str(tmp_path / "out"), "--output_path", str(out),
                     *([flag] if flag else [])]) == 0
        capsys.readouterr()
        recs = samples_by_id(out)
        assert recs["farm_1"]["status"] == "ok"
        assert {recs[f"farm_{i}"]["status"] for i in (2, 3, 4)} == {status}, flag


def test_links_inside_the_root_and_a_linked_root_are_fine(tmp_path, capsys):
    """A dataset on another disk (the root a link), episodes and frames linked to each other inside it."""
    real = tmp_path / "disk2" / "A2A"
    d1 = write_episode(real, "farm_1", LABELS)
    (real / "farm_2").symlink_to("farm_1")                                   # an episode folder, relative link
    d3 = write_episode(real, "farm_3", LABELS)
    frame_of(d3).unlink()
    frame_of(d3).symlink_to(frame_of(d1))                                    # a frame, absolute link
    (d3 / "info.json").unlink()
    (d3 / "info.json").symlink_to("../farm_1/info.json")
    (tmp_path / "A2A").symlink_to(real)
    recs, err = run(tmp_path / "A2A", tmp_path / "out", capsys)
    assert {eid: r["status"] for eid, r in recs.items()} == {"farm_1": "ok", "farm_2": "ok", "farm_3": "ok"}, err


def test_a_link_to_a_device_is_refused_even_when_followed(tmp_path):
    ds = tmp_path / "ds"
    d = write_episode(ds, "farm_1", LABELS)
    frame_of(d).unlink()
    frame_of(d).symlink_to("/dev/zero")
    with pytest.raises(EpisodeAborted) as exc:
        load_episode(ds, "farm_1")
    assert exc.value.reason.startswith(f"farm_1: frames/{FRAME}: a link to /dev/zero, outside the dataset root")
    with pytest.raises(EpisodeAborted) as exc:
        load_episode(ds, "farm_1", follow_links=True)
    assert exc.value.reason == f"farm_1: frames/{FRAME}: not a regular file (a character device)"
    with pytest.raises(EpisodeAborted) as exc:  # the runner's gate, should the listing have been passed
        check_frame_readable(frame_of(d), follow_links=True)
    assert exc.value.reason == f"farm_1: frames/{FRAME}: not a regular file (a character device)"


# ------------------------------------------------------------------------------------ regular files
def test_a_fifo_frame_or_label_aborts_its_episode_instead_of_hanging_the_run(tmp_path, capsys):
    ds = tmp_path / "ds"
    write_episode(ds, "farm_1", LABELS)
    fifos = [frame_of(write_episode(ds, "farm_2", LABELS)), write_episode(ds, "farm_3", LABELS) / "label.json"]
    for fifo in fifos:
        fifo.unlink()
        os.mkfifo(fifo)
    d = write_episode(ds, "farm_4", LABELS)
    (d / "info.json").unlink()
    (d / "info.json").mkdir()
    got: dict = {}
    exc = finishes(lambda: got.update(run(ds, tmp_path / "out", capsys)[0]), *fifos)
    assert exc is None, exc
    recs = got
    assert recs["farm_1"]["status"] == "ok"
    assert recs["farm_2"]["abort_reason"] == f"farm_2: frames/{FRAME}: not a regular file (a FIFO)"
    assert recs["farm_3"]["abort_reason"] == "farm_3: label.json: not a regular file (a FIFO)"
    assert recs["farm_4"]["abort_reason"] == "farm_4: info.json: not a regular file (a directory)"
    assert recs["farm_4"]["upstream_exception"] == "IsADirectoryError"


def test_the_frame_gate_and_the_openai_encoder_never_open_a_fifo(tmp_path):
    """A frame swapped for a FIFO after the episode was loaded: the runner's check, then the backend's read."""
    d = write_episode(tmp_path, "farm_1", LABELS)
    fifo = frame_of(d)
    fifo.unlink()
    os.mkfifo(fifo)
    exc = finishes(lambda: check_frame_readable(fifo), fifo)
    assert isinstance(exc, EpisodeAborted) and exc.reason == f"farm_1: frames/{FRAME}: not a regular file (a FIFO)"
    exc = finishes(lambda: ImagePart(fifo).data_url(), fifo)
    assert isinstance(exc, OSError) and str(exc) == "not a regular file (a FIFO)"


# ------------------------------------------------------------------------------- bounded decoding
def test_oversized_and_bomb_headers_are_refused_from_the_header_in_one_line(tmp_path, capsys):
    ds = tmp_path / "ds"
    write_episode(ds, "farm_1", LABELS)
    cases = {"farm_2": png(20000, 20000),   # over Pillow's error bound: was a 16-line traceback
             "farm_3": png(12000, 12000),   # Pillow only warns: was accepted by verify()
             "farm_4": png(5000, 5000)}     # under Pillow's bounds, over ours
    for eid, data in cases.items():
        frame_of(write_episode(ds, eid, LABELS)).write_bytes(data)
    recs, err = run(ds, tmp_path / "out", capsys)
    assert recs["farm_1"]["status"] == "ok"
    where = f"frames/{FRAME}: image header says"
    assert_one_line_abort(recs, err, "farm_2", f"farm_2: {where} 400,000,000 pixels, over the bound of 16,777,216")
    assert_one_line_abort(recs, err, "farm_3", f"farm_3: {where} 144,000,000 pixels, over the bound of 16,777,216")
    assert_one_line_abort(recs, err, "farm_4", f"farm_4: {where} 5000x5000 = 25,000,000 pixels, over the bound")


def test_a_half_copied_dataset_costs_one_line_per_episode(tmp_path, capsys):
    """Truncated JPEG and PNG frames, zero-byte files, a missing frames folder, a gap in the frames."""
    ds = tmp_path / "ds"
    write_episode(ds, "farm_1", LABELS)
    jpeg = a2a_jpeg()
    frame_of(write_episode(ds, "farm_2", LABELS)).write_bytes(jpeg[: len(jpeg) * 9 // 10])  # passed verify()
    buf = io.BytesIO()
    Image.fromarray(np.zeros((360, 640, 3), "uint8")).save(buf, "PNG")
    frame_of(write_episode(ds, "farm_3", LABELS)).write_bytes(buf.getvalue()[:-40])
    frame_of(write_episode(ds, "farm_4", LABELS)).write_bytes(b"")
    (write_episode(ds, "farm_5", LABELS) / "label.json").write_bytes(b"")
    (write_episode(ds, "farm_6", LABELS) / "info.json").write_bytes(b"")
    write_episode(ds, "farm_7", LABELS, frames=False).joinpath("frames").rmdir()
    frame_of(write_episode(ds, "farm_8", LABELS), "frame_3'2.jpg").unlink()
    frame_of(write_episode(ds, "farm_9", LABELS)).write_bytes(png(640, 360, b"\x01" * 500))  # bogus pixel data
    recs, err = run(ds, tmp_path / "out", capsys)
    assert recs["farm_1"]["status"] == "ok"
    f = f"frames/{FRAME}"
    assert_one_line_abort(recs, err, "farm_2", f"farm_2: {f}: unreadable image (image file is truncated")
    assert_one_line_abort(recs, err, "farm_3", f"farm_3: {f}: unreadable image (")
    assert_one_line_abort(recs, err, "farm_4", f"farm_4: {f}: unreadable image (not a JPEG or PNG image)")
    assert_one_line_abort(recs, err, "farm_5", "farm_5: label.json: invalid JSON (Expecting value: line 1 column 1)")
    assert_one_line_abort(recs, err, "farm_6", "farm_6: info.json: invalid JSON (Expecting value: line 1 column 1)")
    assert_one_line_abort(recs, err, "farm_7", "farm_7: frames/: missing folder")
    assert_one_line_abort(recs, err, "farm_8", "farm_8: frames/frame_3'2.jpg: missing (the decision loop reads")
    assert_one_line_abort(recs, err, "farm_9", f"farm_9: {f}: unreadable image (")
    assert recs["farm_5"]["upstream_exception"] == "JSONDecodeError"
    assert recs["farm_7"]["upstream_exception"] == "FileNotFoundError"


def test_frames_vanishing_mid_episode_abort_at_the_frame(tmp_path):
    """The episode was loaded, then its frames folder went away (a copy being replaced): the gate says so."""
    import shutil

    d = write_episode(tmp_path, "farm_1", LABELS)
    load_episode(tmp_path, "farm_1")
    shutil.rmtree(d / "frames")
    with pytest.raises(EpisodeAborted) as exc:
        check_frame_readable(frame_of(d))
    assert exc.value.reason == f"farm_1: frames/{FRAME}: missing" and exc.value.upstream_exception == "FileNotFoundError"


def test_files_that_make_the_image_parsers_loop_are_refused_by_structure(tmp_path):
    """16 MiB of empty PNG chunks took 6.4 s to open, of empty JPEG comments 8.6 s; both within 16 MiB."""
    d = write_episode(tmp_path, "farm_1", LABELS)
    frame_of(d).write_bytes(png(1, 1, b"\0" * 4, extra_chunks=MAX_PNG_CHUNKS))
    with pytest.raises(EpisodeAborted) as exc:
        check_frame_readable(frame_of(d))
    assert exc.value.reason == f"farm_1: frames/{FRAME}: PNG with more than {MAX_PNG_CHUNKS:,} chunks"
    jpeg = a2a_jpeg()
    frame_of(d).write_bytes(jpeg[:2] + b"\xff\xfe\x00\x02" * MAX_JPEG_SEGMENTS + jpeg[2:])
    with pytest.raises(EpisodeAborted) as exc:
        check_frame_readable(frame_of(d))
    assert exc.value.reason == \
        f"farm_1: frames/{FRAME}: JPEG with more than {MAX_JPEG_SEGMENTS:,} segments before its first scan"
    # the same structures within their bounds are fine: the caps leave real files alone
    frame_of(d).write_bytes(png(1, 1, b"\0" * 4, extra_chunks=MAX_PNG_CHUNKS - 4))
    check_frame_readable(frame_of(d))
    frame_of(d).write_bytes(jpeg[:2] + b"\xff\xfe\x00\x02" * (MAX_JPEG_SEGMENTS - 32) + jpeg[2:])
    check_frame_readable(frame_of(d))
    buf = io.BytesIO()
    Image.frombytes("RGB", (640, 360), jpeg[:640 * 360 * 3].ljust(640 * 360 * 3, b"\0")).save(
        buf, "JPEG", progressive=True)
    frame_of(d).write_bytes(buf.getvalue())
    check_frame_readable(frame_of(d))
