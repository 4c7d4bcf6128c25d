"""A report table as data -- columns, rows of raw values, a caption -- and its Markdown and CSV forms.

Every table of the report is built once as a :class:`Table` and then written by several renderers
(Markdown and CSV here, LaTeX in :mod:`.latex`, HTML in :mod:`.html`), so the forms cannot disagree:
a cell holds the number from the aggregation, and only the renderer rounds it.

- CSV keeps every number exactly as ``results.json`` has it (``repr`` of the float), plus the
  columns that only a spreadsheet needs (``n``, ``aborted`` per group); a text cell a spreadsheet
  would run as a formula (``=...``, ``+``, ``-``, ``@``, a leading tab or carriage return: a
  ``--label`` or a folder name can be anything) gets a leading ``'``, as OWASP advises -- numbers,
  and text that is a plain number, stay as they are;
- Markdown rounds to the column's ``fmt`` (3 decimals for SR / NE / ISR, 4 for BERTScore) and
  escapes ``&``, ``<``, ``>`` and ``|`` in cells, so a ``<script>`` in a name stays text; in the
  caption and notes (prose) only what could open a tag or an entity is escaped;
- an :class:`IntervalCell` (a 95% interval) prints as ``[0.606, 0.654]`` in the column's format, with
  :data:`ZERO_MARK` after it when it is marked where it includes 0; the CSV gives the bounds as two
  number columns of their own instead, so numbers stay numbers; a column ``beside`` another (an interval
  beside its point) is a column of its own in Markdown and one cell with that point in HTML
  (``0.630 [0.606, 0.654]``), so a wide table fits the page;
- LaTeX rounds to ``tex_fmt`` (2 decimals, as the paper prints) and marks the best and second best
  of each ranked column.

    t = Table("demo", "Demo", [Column("method", "Method"), Column("all_SR", "SR", "A2A", better="max", fmt=".3f")],
              [["Random", 0.0833], ["Fixed", 0.25]], caption="12 episodes")
    to_markdown(t)   # '| Method | A2A SR↑ |\n|---|---|\n| Random | 0.083 |\n| Fixed | 0.250 |\n\n12 episodes\n'
    ranks(t, 1, ".3f")  # {1: 1, 0: 2}: Fixed best, Random second
"""

from __future__ import annotations

import csv
import io
import re
from dataclasses import dataclass, field
from typing import Any

ARROWS = {"max": "↑", "min": "↓"}
FORMS = frozenset({"md", "csv", "tex", "html"})
#: First characters that make a spreadsheet read a cell as a formula (OWASP's CSV injection list).
FORMULA_START = ("=", "+", "-", "@", "\t", "\r")
_PLAIN_NUMBER = re.compile(r"[-+]?(\d+(\.\d*)?|\.\d+)([eE][-+]?\d+)?")
#: In Markdown prose: a "<" that could open raw HTML or an autolink, an "&" that could start an entity.
_PROSE_HTML = re.compile(r"<(?=[A-Za-z/!?])|&(?=[#A-Za-z0-9])")
#: After an interval that includes 0 (a difference not told apart from none), where the column asks for it.
ZERO_MARK = "†"


@dataclass(frozen=True)
class IntervalCell:
    """A cell holding a 95% interval; ``mark_zero``: follow it with :data:`ZERO_MARK` when it includes 0."""

    low: float
    high: float
    mark_zero: bool = False

    @property
    def includes_zero(self) -> bool:
        return self.low <= 0.0 <= self.high


@dataclass(frozen=True)
class Column:
    """``key``: the CSV header; ``header`` and ``group``: what a reader sees (``A2A (low)`` over ``SR↑``).

    ``better`` (``max`` / ``min``) makes the column ranked; ``fmt`` / ``tex_fmt`` are format specs for
    numbers (None: the value is text); ``forms`` says which renderers show the column; ``beside``: the key
    of the column whose HTML cell shows this one's value after its own (an interval beside its point).
    """

    key: str
    header: str
    group: str | None = None
    better: str | None = None
    fmt: str | None = None
    tex_fmt: str | None = None
    forms: frozenset = FORMS
    beside: str | None = None

    @property
    def title(self) -> str:
        return self.header + ARROWS.get(self.better or "", "")


@dataclass
class Table:
    name: str  # file stem: table_comparison -> table_comparison.md / .csv / .tex
    title: str
    columns: list[Column]
    rows: list[list[Any]]
    caption: str = ""
    notes: list[str] = field(default_factory=list)

    def visible(self, form: str) -> list[tuple[int, Column]]:
        return [(i, c) for i, c in enumerate(self.columns) if form in c.forms]


def column_groups(cols: list[tuple[int, Column]]) -> list[tuple[str | None, int, int]]:
    """Runs of equal ``group`` as (group, first position, last position), 1-based like \\cmidrule; each
    column without a group is a run of its own."""
    out: list[tuple[str | None, int, int]] = []
    for pos, (_, c) in enumerate(cols, 1):
        if out and out[-1][0] == c.group and c.group is not None:
            out[-1] = (c.group, out[-1][1], pos)
        else:
            out.append((c.group, pos, pos))
    return out


def fmt_value(value: Any, spec: str | None) -> str:
    """A cell for people: ``-`` for a missing value, numbers by ``spec``."""
    if value is None:
        return "-"
    if isinstance(value, IntervalCell):
        text = f"[{fmt_value(value.low, spec)}, {fmt_value(value.high, spec)}]"
        return f"{text} {ZERO_MARK}" if value.mark_zero and value.includes_zero else text
    if spec and isinstance(value, (int, float)) and not isinstance(value, bool):
        return format(value, spec)
    return str(value)


def csv_value(value: Any) -> str:
    """A cell for programs: the exact number (``repr`` round-trips a float), empty for missing, text
    that a spreadsheet would run as a formula behind a ``'`` (``=1+1`` -> ``'=1+1``; ``-0.5`` stays)."""
    if value is None:
        return ""
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, IntervalCell):  # a table gives its bounds columns of their own; this is a fallback
        return f"[{value.low!r}, {value.high!r}]"
    text = str(value)
    if isinstance(value, (int, bool)) or text == "-" or _PLAIN_NUMBER.fullmatch(text):
        return text  # a number, or the report's own "nothing here"
    return "'" + text if text.startswith(FORMULA_START) else text


def ranks(table: Table, col: int, spec: str | None) -> dict[int, int]:
    """Row index -> 1 (best) or 2 (second best) for a ranked column, compared as printed with ``spec``.

    Ties share the rank (two printed ``0.63`` are both bold); second best is the next printed value.
    A column with fewer than two distinct printed values marks nothing: there is no best among equals.
    """
    column = table.columns[col]
    if column.better not in ARROWS:
        return {}
    printed: dict[int, float] = {}
    for i, row in enumerate(table.rows):
        v = row[col]
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            printed[i] = float(fmt_value(v, spec)) if spec else float(v)
    distinct = sorted(set(printed.values()), reverse=column.better == "max")
    if len(distinct) < 2:
        return {}
    out = {i: 1 for i, v in printed.items() if v == distinct[0]}
    if len(printed) > 2:  # with two values, "second best" would only mean "the other one"
        out.update({i: 2 for i, v in printed.items() if v == distinct[1]})
    return out


def _md_cell(text: str) -> str:
    """A table cell as text, whatever it holds: HTML escaped, ``|`` escaped, on one line."""
    text = text.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")
    return text.replace("|", "\\|").replace("\r", " ").replace("\n", " ")


def _md_prose(text: str) -> str:
    """A caption or note: ``<`` and ``&`` escaped where they could start HTML (``accuracy < 0.5`` stays)."""
    return _PROSE_HTML.sub(lambda m: "&lt;" if m.group() == "<" else "&amp;", text)


def to_markdown(table: Table) -> str:
    cols = table.visible("md")
    head = [_md_cell(f"{c.group} {c.title}" if c.group else c.title) for _, c in cols]
    lines = [f"| {' | '.join(head)} |", "|" + "|".join("---" for _ in cols) + "|"]
    for row in table.rows:
        lines.append("| " + " | ".join(_md_cell(fmt_value(row[i], c.fmt)) for i, c in cols) + " |")
    text = "\n".join(lines) + "\n"
    if table.caption:
        text += f"\n{_md_prose(table.caption)}\n"
    for note in table.notes:
        text += f"\n{_md_prose(note)}\n"
    return text


def to_csv(table: Table) -> str:
    cols = table.visible("csv")
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow([c.key for _, c in cols])
    for row in table.rows:
        writer.writerow([csv_value(row[i]) for i, _ in cols])
    return buf.getvalue()
