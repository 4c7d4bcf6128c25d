"""``prepare``: videos + a labels file -> a dataset in the authors' layout; ``prepare --check``: validate one.

    python -m taravln_local.eval prepare --videos clips/ --labels labels.jsonl --output_path my_a2a
    python -m taravln_local.eval prepare --output_path my_a2a --check

For each labels entry, in order, nothing of the episode is visible in the dataset until all of this
passed (:mod:`.staging`):

1. the entry's keys (:mod:`.labels`), and its video found under ``--videos``;
2. unchanged since it was prepared (:mod:`.fingerprint`) and still valid: skipped;
3. ``info.json`` and ``label.json`` written to the staging folder and validated by the data layer,
   faithful and strict (:mod:`.checks`);
4. the video sampled every 0.2 s (:mod:`.frames`), boxed into 640x360 (:mod:`.fit`), written as
   ``frames/frame_{S}'{T}.jpg``; the labels must lie inside the video, and the video must reach the
   last frame the longest variant's decision loop reads (agrivln: ``int(STOP start)'8``, one second
   more when the STOP starts past x.6 s);
5. validated again with the frames, then renamed into place with its ``.prepared.json``.

A problem ends that episode with one line (``labels.jsonl:3: farm_903: ...``) and the others go on;
an episode prepared before stays as it was. Exit codes: docs/commands.md ("Exit codes"); PyAV missing is
an unusable argument (one line).
"""

from __future__ import annotations

import logging
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from taravln_local.config.fields import check_fields, option, split_list, written_config
from taravln_local.config.sections import OutputOptions
from taravln_local.data.episode import Segment, first_stop_start
from taravln_local.data.load import discover_episodes
from taravln_local.data.safe_files import Confinement
from taravln_local.errors import UsageError
from taravln_local.outputs.folder_lock import FolderLock
from taravln_local.progress import PrepareProgress
from taravln_local.recordings.checks import episode_problems, sampling_bound
from taravln_local.recordings.fingerprint import SIDECAR, VERSION, fingerprint, read_sidecar, same, write_sidecar
from taravln_local.recordings.fit import FITS, HEIGHT, WIDTH, fit_image
from taravln_local.recordings.frames import VideoError, import_av, sample_video
from taravln_local.recordings.labels import LabelEntry, past_video_end, read_labels
from taravln_local.recordings.prepare_summary import PrepareSummary
from taravln_local.recordings.staging import JPEG_QUALITY, StagedEpisode, Staging
from taravln_local.timecode import longest_horizon

log = logging.getLogger(__name__)

VIDEO_SUFFIXES = (".mp4", ".mov", ".mkv", ".avi", ".webm", ".m4v", ".mts", ".ts")
FRAME_NAME = re.compile(r"^frame_[0-9]+'[0-9]\.jpg$")
SAMPLING = "frame on screen at t: last pts <= t; t = 0, 0.2, ... < end"


@dataclass
class PrepareConfig:
    videos: str | None = option(None, "folder of videos (a label's relative 'video' path is looked up in it), "
                                "or comma-separated video files", takes="list")
    labels: str | None = option(None, "labels file: JSONL, one object per episode (docs/prepare.md), or CSV, "
                                "one row per segment")
    output_path: str = option(None, "the dataset folder: {place}_{id}/info.json, label.json, frames/ "
                              "(with --check: the folder to validate, the authors' or ours)")
    check: bool = option(False, "validate the dataset folder --output_path as run would, writing nothing")
    fit: str = option("letterbox", "non-16:9 pictures into 640x360: letterbox (whole picture, black bars) or "
                      "crop (centre, no bars)", FITS)
    progress: str = OutputOptions.progress.field()
    follow_links: bool = option(False, "--check: follow symlinks that leave the dataset root")
    config: str | None = option(None, "TOML/JSON file with these keys")

    def __post_init__(self) -> None:
        check_fields(self, ("output_path",))
        if self.check and (self.videos or self.labels):
            raise UsageError("--check validates the dataset folder --output_path only; leave out --videos and --labels")
        if not self.check:
            for name in ("videos", "labels"):
                if not getattr(self, name):
                    raise UsageError(f"--{name} is required (or --check to validate --output_path)")

    @property
    def video_list(self) -> list[str]:
        return split_list(self.videos)

    def settings(self) -> dict[str, Any]:
        """What shapes the frames: part of every episode's fingerprint."""
        return {"fit": self.fit, "size": [WIDTH, HEIGHT], "step_s": 0.2, "jpeg_quality": JPEG_QUALITY,
                "sampling": SAMPLING}

    def to_dict(self) -> dict[str, Any]:
        return written_config(self)


# --------------------------------------------------------------------------------------------- videos
class VideoSource:
    """Where a label's ``video`` is: absolute as given; relative under a ``--videos`` folder, or one of the
    ``--videos`` files named by path or by file name."""

    def __init__(self, items: list[str]):
        self.dirs: list[Path] = []
        self.files: list[Path] = []
        for item in items:
            p = Path(item).expanduser()
            if p.is_dir():
                self.dirs.append(p)
            elif p.exists():
                self.files.append(p)
            else:
                raise UsageError(f"--videos {item}: no such file or folder")
        self.used: set[Path] = set()

    def find(self, name: str) -> Path | None:
        p = Path(name).expanduser()
        if p.is_absolute():
            found: Path | None = p
        else:
            found = next((d / p for d in self.dirs if (d / p).exists() or (d / p).is_symlink()), None)
            if found is None:
                found = next((f for f in self.files if f == p or f.name == name), None)
        if found is not None:
            self.used.add(found.resolve())
        return found

    def unused(self) -> list[Path]:
        """Videos under ``--videos`` that no labels entry names (a forgotten line, or a misspelt name)."""
        candidates = list(self.files)
        for d in self.dirs:
            candidates += sorted(q for q in d.rglob("*") if q.suffix.lower() in VIDEO_SUFFIXES and q.is_file())
        return [q for q in candidates if q.resolve() not in self.used]


# --------------------------------------------------------------------------------------------- prepare
class _Run:
    """One ``prepare``: the shared state of the episodes' steps."""

    def __init__(self, cfg: PrepareConfig, dataset: Path, videos: VideoSource, progress: PrepareProgress):
        self.cfg, self.dataset, self.videos, self.progress = cfg, dataset, videos, progress
        self.inside = Confinement.of(dataset)
        self.settings = cfg.settings()
        self.report = PrepareSummary("prepare")

    def problem(self, line: str) -> None:
        self.progress.clear()
        log.warning("problem: %s", line)
        self.report.problems.append(line)

    def warn(self, line: str) -> None:
        self.progress.clear()
        log.warning("warning: %s", line)
        self.report.warnings.append(line)

    def episode(self, entry: LabelEntry, staging: Staging) -> bool:
        """Prepare (or skip) one entry; False when it had a problem (already reported)."""
        video = self.videos.find(entry.video)
        if video is None:
            where = ", ".join(str(x) for x in self.videos.dirs + self.videos.files)
            self.problem(entry.problem(f"video {entry.video!r}: not found in --videos ({where})"))
            return False
        try:
            fp = fingerprint(entry.data, video, self.settings)
        except OSError as e:
            what = "not found" if isinstance(e, FileNotFoundError) else f"unreadable ({e.strerror or e})"
            self.problem(entry.problem(f"video {video}: {what}"))
            return False
        target = self.dataset / entry.episode_id
        if target.exists() or target.is_symlink():
            side = read_sidecar(target) if target.is_dir() and not target.is_symlink() else None
            if side is None:
                self.problem(entry.problem(f"{target} exists and was not made by prepare (no {SIDECAR}); "
                                           "it is left as it is: move it away or choose another episode_id"))
                return False
            if same(side["fingerprint"], fp) and not episode_problems(target, self.inside)[0]:
                decoded = side.get("decoded") or {}
                self.report.unchanged += 1
                self.report.frames += int(decoded.get("grid_frames") or 0)
                self.report.seconds += float(decoded.get("end_s") or 0.0)
                return True
        staged = staging.episode(entry.episode_id)
        try:
            return self._make(entry, video, fp, staged)
        except OSError as e:
            self.problem(entry.problem(f"cannot write the episode ({e.strerror or e})"))
            return False
        finally:
            staged.discard()

    def _make(self, entry: LabelEntry, video: Path, fp: dict[str, Any], staged: StagedEpisode) -> bool:

        label = entry.data["label"]
        staged.write_json(entry.info(), label)
        problems, warnings = episode_problems(staged.dir, self.inside, frames=False)
        if problems:
            for p in problems:
                self.problem(f"{entry.where}: {p}")
            return False

        def emit(t: Any, image: Any) -> None:
            staged.write_frame(t, image)  # boxed into 640x360 by sample_video, in one resize
            self.progress.frame()

        try:
            summary = sample_video(video, emit, fit=self.cfg.fit, until=sampling_bound(label))
        except VideoError as e:
            self.problem(entry.problem(f"video {video.name}: {e}"))
            return False
        line = past_video_end(label, summary.end_s) or self._too_short(label, summary.end_s, summary.grid_frames)
        if line:
            self.problem(entry.problem(line))
            return False
        problems, warnings = episode_problems(staged.dir, self.inside, frames=True)
        if problems:
            for p in problems:
                self.problem(f"{entry.where}: {p}")
            return False
        for w in warnings:
            self.warn(f"{entry.where}: {w}")
        if summary.frames_dropped:
            self.warn(entry.problem(f"video {video.name}: {summary.frames_dropped} frames with timestamps that "
                                    "do not increase were dropped"))
        if summary.first_picture_s > 0.05:
            self.warn(entry.problem(f"video {video.name}: the first picture comes {summary.first_picture_s:.2f} s "
                                    "after the file's start; label times count from the first picture"))
        decoded = {**summary.to_dict(), "video": str(video), "fit": self.cfg.fit, "version": VERSION}
        write_sidecar(staged.dir, fp, decoded)
        staged.commit()
        self.report.prepared += 1
        self.report.frames += summary.grid_frames
        self.report.seconds += summary.end_s
        return True

    @staticmethod
    def _too_short(label: list[dict[str, Any]], end_s: float, n_frames: int) -> str | None:
        """The longest variant's decision loop (agrivln) reads ``0'0 .. int(sst)'8``, or ``int(sst)+1'8`` when
        the fraction of sst is above .6: a video that stops earlier gives that variant no frame to decide on."""
        sst = first_stop_start([Segment(s["time_range"][0], s["time_range"][1], s["action"]) for s in label])
        needed = longest_horizon(sst) if sst is not None else []
        if len(needed) <= n_frames:
            return None
        return (f"frames/frame_{needed[n_frames]}.jpg: the video ends at {end_s:.2f} s, but the decision loop "
                f"reads frames up to {needed[-1]} (int(STOP start) + 0.8 s, or + 1.8 s when the STOP starts past x.6 s: "
                "the longest horizon, --protocol_variant agrivln's); record at least 1.2 s past the STOP start")


def prepare_dataset(cfg: PrepareConfig) -> PrepareSummary:
    """Prepare every labels entry of ``cfg``; problems are logged one line each and counted."""

    import_av()  # one line naming the extra, before anything is read or written
    entries, label_problems = read_labels(Path(cfg.labels or ""))
    videos = VideoSource(cfg.video_list)
    dataset = Path(cfg.output_path)
    progress = PrepareProgress(len(entries) + len(label_problems), cfg.progress)
    run = _Run(cfg, dataset, videos, progress)
    run.report.episodes = len(entries) + len(label_problems)
    for line in label_problems:
        run.problem(line)
    run.report.failed += len(label_problems)
    progress.done = len(label_problems)
    with FolderLock(dataset, "prepare"), Staging(dataset) as staging:
        for entry in entries:
            progress.start(entry.episode_id)
            if not run.episode(entry, staging):
                run.report.failed += 1
            progress.finish()
    progress.close()
    unused = videos.unused()
    if unused:
        names = ", ".join(q.name for q in unused[:5]) + (", ..." if len(unused) > 5 else "")
        run.warn(f"{len(unused)} video{'s' * (len(unused) != 1)} under --videos not used by any episode: {names}")
    return run.report


# ----------------------------------------------------------------------------------------------- check
def check_dataset(cfg: PrepareConfig) -> PrepareSummary:
    """Validate every episode folder under ``cfg.output_path`` as ``run`` would (both modes, every frame
    the decision loop reads decoded); writes nothing."""

    root = Path(cfg.output_path)
    ids = discover_episodes(root)  # UsageError: missing root, or no episode folder in it
    inside = Confinement.of(root, cfg.follow_links)
    report = PrepareSummary("check", episodes=len(ids))
    progress = PrepareProgress(len(ids), cfg.progress)
    for eid in ids:
        progress.start(eid)
        folder = root / eid
        problems, warnings = episode_problems(folder, inside, decode=True)
        progress.clear()
        for p in problems:
            log.warning("problem: %s", p)
        for w in warnings:
            log.warning("warning: %s", w)
        report.problems += problems
        report.warnings += warnings
        if problems:
            report.failed += 1
        else:
            report.ok += 1
            n = _count_frames(folder / "frames")
            report.frames += n
            report.seconds += n * 0.2
        progress.finish()
    progress.close()
    return report


def _count_frames(frames: Path) -> int:
    try:
        with os.scandir(frames) as it:
            return sum(1 for e in it if FRAME_NAME.match(e.name))
    except OSError:
        return 0


def run_prepare(cfg: PrepareConfig) -> int:
    """The CLI's entry: the report's summary on stdout; 0 without problems, 1 with some."""
    report = check_dataset(cfg) if cfg.check else prepare_dataset(cfg)
    print(report.summary())
    if not cfg.check and report.prepared + report.unchanged:
        print(f"next: python -m taravln_local.eval run --dataset {cfg.output_path} --output_path OUT --model ...")
    return 1 if report.problems else 0
