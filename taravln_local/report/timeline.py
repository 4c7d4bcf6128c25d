"""``episodes/<episode_id>.png``: one episode as the paper's Figure 4 shows it, drawn from the records.

Top to bottom, for one run or two (``A`` and ``B``, see :mod:`.episode_pick`):

1. a strip of the frames at the *pivotal* decisions -- where either run's action or subtask state
   changed (at most :data:`MAX_FRAMES`, the first and last decision always in) -- each with the
   labelled action and each run's predicted action, ✓ or ✗ from the step's ``judge``;
2. actions over time: the labelled segments, then each run's decisions coloured by action with a
   thin right (green) / wrong (red) strip under them; numbered lines tie the strip's frames in;
3. subtask states over time, from each record's ``state_log`` (pending / doing / done);
4. the original instruction and each translation, the translator's edits highlighted (difflib).

Without the dataset (see :mod:`.episode_source`) parts 1 and 2 lose frames and labels and say so.
The figure is laid out by hand in inches (no automatic layout), so long runs of text wrap at a width
measured once on the canvas and nothing overlaps whatever the episode's length. Its size is bounded
whatever the records hold: at most :data:`MAX_STATE_ROWS` subtask rows per run (the subtasks whose
state changed first, then a ``+N more`` row) and :data:`MAX_TEXT_LINES` lines per instruction.

    path, note = draw_timeline("farm_2", [baseline_run, tara_run], Path("report/episodes/farm_2.png"))
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from taravln_local.actions import FORWARD, LEFT_ROTATE, RIGHT_ROTATE, STOP, WAIT
from taravln_local.data.episode import first_stop_start
from taravln_local.protocol.judge import VARIANT_START
from taravln_local.record import EpisodeRecord
from taravln_local.report import names
from taravln_local.report.charts import DPI, new_figure, save
from taravln_local.report.episode_source import EpisodeSource, open_episode
from taravln_local.report.inputs import RunInput
from taravln_local.report.instruction_diff import diff_words
from taravln_local.timecode import to_seconds

MAX_FRAMES = 8
#: Subtask rows drawn per run; the rest are one "+N more" row (a valid faithful list has no length cap).
MAX_STATE_ROWS = 12
#: Lines of one instruction block; the full text is in index.html.
MAX_TEXT_LINES = 40
STEP_S = 0.2
ACTION_COLORS = {FORWARD: "#4c72b0", LEFT_ROTATE: "#dd8452", RIGHT_ROTATE: "#8172b3", STOP: "#222222",
                 WAIT: "#cfcfcf", None: "#f0f0f0"}
SHORT = {FORWARD: "FORWARD", LEFT_ROTATE: "LEFT", RIGHT_ROTATE: "RIGHT", STOP: "STOP", WAIT: "WAIT"}
STATE_COLORS = {"pending": "#e6e6e6", "doing": "#f2b134", "done": "#55a868"}
RIGHT, WRONG = "#2e8b57", "#c0392b"
LETTERS = "AB"
WIDTH_IN = 14.0
LEFT_IN, RIGHT_IN = 1.25, 1.35  # the right margin holds the panels' legends
MONO = "DejaVu Sans Mono"


def short(action: str | None) -> str:
    return SHORT.get(action, action or "none") if action is not None else "none"


@dataclass
class Track:
    """One run's side of the figure."""

    letter: str
    run: RunInput
    record: EpisodeRecord

    @functools.cached_property
    def actions(self) -> dict[float, tuple[str, str | None, str | None]]:
        """seconds -> (S'T, action, judge)"""
        return {to_seconds(s.time): (s.time, s.action, s.judge) for s in self.record.steps}

    @functools.cached_property
    def states(self) -> list[tuple[float, dict[int, str]]]:
        """``state_log`` as (seconds, {subtask number: state}), in time order."""
        out = []
        for entry in self.record.state_log or []:
            try:
                t = to_seconds(entry.get("time"))
            except (ValueError, AttributeError):
                continue
            states = {}
            for item in entry.get("subtask_list") or []:
                if isinstance(item, dict) and isinstance(item.get("step"), int):
                    states[item["step"]] = str(item.get("state"))
            out.append((t, states))
        return sorted(out, key=lambda x: x[0])

    @functools.cached_property
    def state_rows(self) -> tuple[list[int], int]:
        """The subtask numbers drawn (at most :data:`MAX_STATE_ROWS`: those that ever left ``pending``
        first, then the lowest others), in number order, and how many are left out."""
        numbers = sorted({n for _, s in self.states for n in s})
        moved = {n for _, s in self.states for n, state in s.items() if state != "pending"}
        keep = [n for n in numbers if n in moved][:MAX_STATE_ROWS]
        keep += [n for n in numbers if n not in moved][:MAX_STATE_ROWS - len(keep)]
        return sorted(keep), len(numbers) - len(keep)

    def summary(self) -> str:
        r = self.record
        if not r.ok:
            return f"{self.letter}: {self.run.name} -- aborted ({r.abort_reason})"
        ne = f"{r.NE:.2f}" if isinstance(r.NE, (int, float)) else "-"
        return f"{self.letter}: {self.run.name} -- SR {r.SR}, NE {ne} m, {r.type}, {len(r.steps)} decisions"


def pivotal_times(tracks: list[Track]) -> list[float]:
    """Decision times where any run's action or subtask states changed (first and last always in)."""
    times: set[float] = set()
    for tr in tracks:
        acts = sorted(tr.actions.items())
        if not acts:
            continue
        times.add(acts[0][0])
        times.add(acts[-1][0])
        for (_, (_, prev, _)), (t, (_, act, _)) in zip(acts, acts[1:]):
            if act != prev:
                times.add(t)
        states = tr.states
        step_times = {t for t, _ in acts}
        for (_, prev), (t, cur) in zip(states, states[1:]):
            if prev != cur:  # the log entry at t holds the state after the decision before t
                before = max((s for s in step_times if s < t), default=None)
                if before is not None:
                    times.add(before)
    ordered = sorted(times)
    if len(ordered) <= MAX_FRAMES:
        return ordered
    inner = ordered[1:-1]
    keep = [inner[round(i * (len(inner) - 1) / (MAX_FRAMES - 3))] for i in range(MAX_FRAMES - 2)]
    return [ordered[0]] + sorted(set(keep)) + [ordered[-1]]


def _time_str(tracks: list[Track], t: float) -> str | None:
    for tr in tracks:
        hit = tr.actions.get(t)
        if hit:
            return hit[0]
    return None


def _mark(judge: str | None) -> tuple[str, str]:
    if judge == "True":
        return "✓", RIGHT
    if judge == "False":
        return "✗", WRONG
    return "?", "#777777"


# ----------------------------------------------------------------------------------------- panels
def _add_axes(fig: Any, top_in: float, height_in: float, total_in: float, left_in: float = LEFT_IN,
              width_in: float | None = None) -> Any:
    width_in = width_in if width_in is not None else WIDTH_IN - left_in - RIGHT_IN
    return fig.add_axes([left_in / WIDTH_IN, 1 - (top_in + height_in) / total_in, width_in / WIDTH_IN,
                         height_in / total_in])


def _draw_strip(fig: Any, tracks: list[Track], source: EpisodeSource, times: list[float], top: float,
                total: float, frame_w: float, frame_h: float) -> None:
    gap = 0.12
    span = len(times) * frame_w + (len(times) - 1) * gap
    x0 = LEFT_IN + max(0.0, (WIDTH_IN - LEFT_IN - RIGHT_IN - span) / 2)
    for k, t in enumerate(times):
        ax = _add_axes(fig, top + 0.22, frame_h, total, x0 + k * (frame_w + gap), frame_w)
        ts = _time_str(tracks, t) or f"{t:.1f}"
        image = source.frame(ts)
        if image is not None:
            ax.imshow(image, aspect="auto")
        else:
            ax.set_facecolor("#eeeeee")
            ax.text(0.5, 0.5, "no frame", ha="center", va="center", fontsize=8, color="#777777",
                    transform=ax.transAxes)
        ax.set_xticks([])
        ax.set_yticks([])
        ax.set_title(f"({k + 1})  t = {t:.1f} s", fontsize=8, pad=3)
        lines = []
        label = source.label_at(t)
        if source.labels is not None:
            lines.append((f"label  {short(label)}", "#333333"))
        for tr in tracks:
            hit = tr.actions.get(t)
            if hit is None:
                lines.append((f"{tr.letter}  --", "#999999"))
            else:
                mark, color = _mark(hit[2])
                lines.append((f"{tr.letter}  {short(hit[1])} {mark}", color))
        for j, (text, color) in enumerate(lines):
            ax.text(0.02, -0.06 - j * 0.16 * (1.1 / frame_h), text, transform=ax.transAxes, ha="left", va="top",
                    fontsize=8, color=color, family="DejaVu Sans")


def _draw_actions(ax: Any, tracks: list[Track], source: EpisodeSource, times: list[float], x_max: float,
                  eval_start: float | None) -> None:
    rows = (["label"] if source.labels is not None else []) + [f"{tr.letter}" for tr in tracks]
    y = {name: len(rows) - 1 - i for i, name in enumerate(rows)}
    if source.labels is not None:
        for seg in source.labels:
            start, end = seg.start, min(seg.end, x_max)
            if end <= start:
                continue
            color = ACTION_COLORS.get(seg.action, "#bbbbbb")
            ax.broken_barh([(start, end - start)], (y["label"] - 0.35, 0.7), color=color)
            if end - start > 0.9:
                ax.text((start + end) / 2, y["label"], short(seg.action), ha="center", va="center", fontsize=7.5,
                        color="white" if seg.action not in (WAIT,) else "#333333")
    for tr in tracks:
        _draw_decisions(ax, tr, y[tr.letter])
    previous, level = None, 0
    for k, t in enumerate(times):
        # numbers closer than ~0.2 in would overlap: alternate them between two heights
        level = 1 - level if previous is not None and (t - previous) < 0.045 * x_max else 0
        previous = t
        ax.axvline(t + STEP_S / 2, color="#888888", linestyle=":", linewidth=0.8, zorder=0)
        ax.text(t + STEP_S / 2, len(rows) - 0.45 + 0.32 * level, f"({k + 1})", ha="center", va="bottom",
                fontsize=7, color="#555555")
    if eval_start is not None:
        ax.axvline(eval_start, color=WRONG, linestyle="--", linewidth=0.9)
        ax.text(eval_start, -0.75, " evaluation starts", fontsize=7, color=WRONG, va="center", ha="left")
    ax.set_yticks(list(y.values()), [("labelled" if n == "label" else n) for n in y], fontsize=8)
    ax.set_ylim(-0.9, len(rows) - 0.1)
    ax.set_xlim(0, x_max)
    ax.tick_params(axis="x", labelsize=8)
    ax.set_title("actions over time (upper bar: action; lower strip: judged right / wrong)", fontsize=8.5,
                 loc="left", pad=20)
    ax.spines[["top", "right"]].set_visible(False)
    from matplotlib.patches import Patch

    handles = [Patch(color=ACTION_COLORS[a], label=short(a)) for a in (FORWARD, LEFT_ROTATE, RIGHT_ROTATE, STOP)]
    if source.labels is not None:
        handles.append(Patch(color=ACTION_COLORS[WAIT], label="WAIT (label)"))
    handles += [Patch(color=RIGHT, label="right"), Patch(color=WRONG, label="wrong")]
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=7, frameon=False,
              handlelength=1.2, borderaxespad=0.2)


def _draw_decisions(ax: Any, tr: Track, row: float) -> None:
    """One run's decisions: one bar collection per colour (not one per decision: a long episode stays fast)."""
    upper: dict[str, list[tuple[float, float]]] = {}
    lower: dict[str, list[tuple[float, float]]] = {}
    for t, (_, action, judge) in sorted(tr.actions.items()):
        upper.setdefault(ACTION_COLORS.get(action, "#bbbbbb"), []).append((t, STEP_S * 0.95))
        color = RIGHT if judge == "True" else WRONG if judge == "False" else "#bbbbbb"
        lower.setdefault(color, []).append((t, STEP_S * 0.95))
    for color, spans in upper.items():
        ax.broken_barh(spans, (row - 0.05, 0.42), color=color)
    for color, spans in lower.items():
        ax.broken_barh(spans, (row - 0.37, 0.22), color=color)


def state_row_labels(tracks: list[Track]) -> list[tuple[Track, int | None, str]]:
    """The states panel's rows, top to bottom: (track, subtask number or None for ``+N more``, label)."""
    rows: list[tuple[Track, int | None, str]] = []
    for tr in tracks:
        numbers, hidden = tr.state_rows
        rows += [(tr, n, f"{tr.letter} subtask {n}") for n in numbers]
        if hidden:
            rows.append((tr, None, f"{tr.letter} +{hidden} more"))
    return rows


def _state_spans(states: list[tuple[float, dict[int, str]]], n: int) -> dict[str | None, list[tuple[float, float]]]:
    """Subtask ``n``'s state over time as spans per state, equal neighbours merged."""
    spans: dict[str | None, list[tuple[float, float]]] = {}
    last: tuple[str | None, float, float] | None = None
    for j, (t, s) in enumerate(states):
        end = states[j + 1][0] if j + 1 < len(states) else t + STEP_S
        state = s.get(n)
        if last is not None and last[0] == state and last[2] == t:
            last = (state, last[1], end)
            continue
        if last is not None:
            spans.setdefault(last[0], []).append((last[1], last[2] - last[1]))
        last = (state, t, end)
    if last is not None:
        spans.setdefault(last[0], []).append((last[1], last[2] - last[1]))
    return spans


def _draw_states(ax: Any, tracks: list[Track], x_max: float) -> None:
    rows = state_row_labels(tracks)
    labels = []
    for i, (tr, n, label) in enumerate(rows):
        y = len(rows) - 1 - i
        labels.append((y, label))
        if n is None:
            continue
        for state, spans in _state_spans(tr.states, n).items():
            ax.broken_barh(spans, (y - 0.35, 0.7), color=STATE_COLORS.get(state or "", "#ffffff"),
                           edgecolor="none")
    ax.set_yticks([y for y, _ in labels], [text for _, text in labels], fontsize=7.5)
    ax.set_ylim(-0.6, max(len(rows), 1) - 0.4)
    ax.set_xlim(0, x_max)
    ax.set_xlabel("time (s)", fontsize=8)
    ax.tick_params(axis="x", labelsize=8)
    without = [tr.letter for tr in tracks if not any(s for _, s in tr.states)]
    ax.set_title("subtask states over time (state_log)" + (f"; {' and '.join(without)}: no subtask list"
                                                           if without else ""), fontsize=8.5, loc="left")
    ax.spines[["top", "right"]].set_visible(False)
    from matplotlib.patches import Patch

    ax.legend(handles=[Patch(color=c, label=s) for s, c in STATE_COLORS.items()], loc="upper left",
              bbox_to_anchor=(1.0, 1.0), fontsize=7, frameon=False, handlelength=1.2, borderaxespad=0.2)


def _wrap(words: list[tuple[str, bool]], width: int) -> list[list[tuple[int, str, bool]]]:
    """Greedy wrap to ``width`` characters: lines of (column, word, highlighted)."""
    lines: list[list[tuple[int, str, bool]]] = [[]]
    col = 0
    for word, mark in words:
        if col and col + 1 + len(word) > width:
            lines.append([])
            col = 0
        start = col + (1 if col else 0)
        lines[-1].append((start, word, mark))
        col = start + len(word)
    return lines


def _bounded(lines: list[list[tuple[int, str, bool]]]) -> list[list[tuple[int, str, bool]]]:
    """At most :data:`MAX_TEXT_LINES` lines, the last saying how many more there are."""
    if len(lines) <= MAX_TEXT_LINES:
        return lines
    more = len(lines) - MAX_TEXT_LINES + 1
    return lines[:MAX_TEXT_LINES - 1] + [[(0, f"... +{more} more lines (the whole text is in index.html)", False)]]


def _instruction_blocks(tracks: list[Track]) -> list[tuple[str, list[tuple[str, bool]], str]]:
    """(heading, words, highlight colour) for the original and each run's translation."""
    original = next((tr.record.before_instruction for tr in tracks if tr.record.before_instruction), "") or ""
    blocks: list[tuple[str, list[tuple[str, bool]], str]] = []
    translations = [(tr, tr.record.after_instruction) for tr in tracks if tr.record.after_instruction]
    removed: set[int] = set()
    diffs = []
    for tr, after in translations:
        before_words, after_words = diff_words(original, after)
        removed |= {i for i, (_, gone) in enumerate(before_words) if gone}
        diffs.append((tr, after_words))
    words = [(w, i in removed) for i, w in enumerate(original.split())]
    blocks.append(("original instruction" + (" (red: removed or replaced by the translator)" if diffs else ""),
                   words, "#f6c6c0"))
    for tr, after_words in diffs:
        blocks.append((f"{tr.letter}'s translation (green: added)", after_words, "#c6ecc0"))
    for tr in tracks:
        if not tr.record.after_instruction:
            why = ("a policy, no language model" if names.is_policy(tr.run.model_config) else
                   "the translator is off: the instruction went to the subtask list as written"
                   if not names.translates(tr.run.model_config) else "the translator gave none")
            blocks.append((f"{tr.letter}: no translation ({why})", [], ""))
    return blocks


def draw_timeline(episode_id: str, runs: list[RunInput], path: Path) -> tuple[Path, str | None]:
    """Draw the figure for one episode and one or two runs; returns ``path`` and what it had to leave out
    (e.g. ``dataset not found at ...: no frames, no labelled actions``), or None."""
    tracks = [Track(LETTERS[i], r, r.by_id[episode_id]) for i, r in enumerate(runs[:2])]
    cfg = runs[0].config
    source = open_episode(cfg.dataset_path, episode_id, bool(cfg.follow_links))
    times = pivotal_times(tracks)
    last = max((t for tr in tracks for t in tr.actions), default=0.0)
    stop_label = first_stop_start(source.labels or [])
    x_max = max(last + STEP_S, (stop_label or 0) + 1.0) + 0.2
    eval_start = VARIANT_START.get(cfg.protocol_variant or "")

    frame_w = min(2.3, (WIDTH_IN - LEFT_IN - RIGHT_IN - 0.12 * (max(len(times), 1) - 1)) / max(len(times), 1))
    frame_h = frame_w * 9 / 16 if source.episode is not None else 0.3  # no dataset: a slim "no frame" row
    text_lines = (1 if source.labels is not None else 0) + len(tracks)
    strip_h = 0.22 + frame_h + 0.08 + 0.17 * text_lines + 0.15
    n_rows = (1 if source.labels is not None else 0) + len(tracks)
    actions_h = 0.34 * n_rows + 0.75
    n_states = len(state_row_labels(tracks))
    states_h = (0.2 * n_states + 0.7) if n_states else 0.0
    font_pt = 8.5
    char_w_in = mono_char_width_in(font_pt)
    chars = int((WIDTH_IN - 0.5 - 0.25) / char_w_in)
    blocks = [(h, _bounded(_wrap(w, chars)) if w else [], c) for h, w, c in _instruction_blocks(tracks)]
    line_in = font_pt * 1.45 / 72
    text_h = sum(0.2 + len(lines) * line_in + 0.08 for _, lines, _ in blocks) + 0.1
    title_h = 0.3 + 0.2 * len(tracks) + (0.2 if source.note else 0.0)
    total = title_h + strip_h + actions_h + 0.35 + states_h + (0.3 if states_h else 0) + text_h + 0.1

    fig = new_figure(WIDTH_IN, total)
    fig.set_layout_engine(None)
    y = 0.12
    fig.text(LEFT_IN / WIDTH_IN, 1 - y / total, f"Episode {episode_id}", fontsize=12, weight="bold", va="top")
    y += 0.3
    for tr in tracks:
        fig.text(LEFT_IN / WIDTH_IN, 1 - y / total, tr.summary(), fontsize=9, va="top")
        y += 0.2
    if source.note:
        fig.text(LEFT_IN / WIDTH_IN, 1 - y / total, f"note: {source.note}", fontsize=8.5, va="top", color=WRONG)
        y += 0.2
    y = title_h
    if times:
        _draw_strip(fig, tracks, source, times, y, total, frame_w, frame_h)
    y += strip_h + 0.1
    _draw_actions(_add_axes(fig, y + 0.2, actions_h - 0.55, total), tracks, source, times, x_max, eval_start)
    y += actions_h + 0.35
    if states_h:
        _draw_states(_add_axes(fig, y, states_h - 0.45, total), tracks, x_max)
        y += states_h + 0.3
    text_ax = _add_axes(fig, y, text_h, total, 0.25, WIDTH_IN - 0.5)
    text_ax.set_axis_off()
    _draw_text_blocks(fig, text_ax, blocks, text_h, font_pt, char_w_in, line_in)
    return save(fig, path), source.note


def _draw_text_blocks(fig: Any, ax: Any, blocks: list, height_in: float, font_pt: float, char_w_in: float,
                      line_in: float) -> None:
    from matplotlib.patches import Rectangle

    width_in = ax.get_position().width * WIDTH_IN
    fx, fy = char_w_in / width_in, line_in / height_in  # one character / one line in axes fractions
    y = 1.0
    for heading, lines, color in blocks:
        ax.text(0, y, heading, transform=ax.transAxes, fontsize=8.5, weight="bold", va="top")
        y -= 0.2 / height_in
        for line in lines:
            for col, word, mark in line:
                if mark and color:
                    ax.add_patch(Rectangle((col * fx - fx * 0.15, y - fy * 0.92), (len(word) + 0.3) * fx, fy * 0.9,
                                           transform=ax.transAxes, color=color, linewidth=0, zorder=0))
            text = _render_line(line)
            ax.text(0, y, text, transform=ax.transAxes, fontsize=font_pt, family=MONO, va="top",
                    zorder=1)
            y -= fy
        y -= 0.08 / height_in


@functools.lru_cache(maxsize=8)
def mono_char_width_in(font_pt: float) -> float:
    """One character of the monospace font as Agg really draws it, in inches (hinting rounds the advance
    to whole pixels, so the font's nominal 0.602 em drifts by a word over a line)."""
    fig = new_figure(8, 1)
    text = fig.text(0, 0, "x" * 200, fontsize=font_pt, family=MONO)
    width_px = text.get_window_extent(fig.canvas.get_renderer()).width
    return width_px / 200 / DPI


def _render_line(line: list[tuple[int, str, bool]]) -> str:
    out = ""
    for col, word, _ in line:
        out += " " * (col - len(out)) + word
    return out

