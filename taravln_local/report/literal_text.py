"""Every text a report figure draws is drawn as the characters it holds: never mathtext, never TeX.

matplotlib reads a string with two ``$`` as mathtext (and, under ``text.usetex``, every string as
TeX). A report draws what models and users wrote -- translations, instructions, ``--label``,
folder names -- so ``$\\frac$`` in a translation would make ``savefig`` raise and ``$10 to $20``
would come out as math. :func:`save_literal` is the one way the report saves a figure, and it makes
the whole figure literal just before drawing it, whichever call added the text:

- every Text (titles, labels, annotations, legend entries, ``fig.text``) gets ``parse_math=False``
  and ``usetex=False``;
- tick labels given as strings (``set_xticks(ticks, labels)``: any formatter but a numeric one)
  get their ``$`` escaped instead, because a numeric axis' tick labels are the formatter's own
  mathtext (``$\\mathdefault{10^{-1}}$`` on a log axis) and must keep being parsed;
- the drawing runs under ``text.usetex: False``, so ticks created while drawing follow suit (their
  ``parse_math`` stays on: a string tick label is escaped by its formatter, a number's is mathtext).

    fig = new_figure(8, 3)
    fig.text(0, 0, r"$\\frac$ and $10 to $20")   # drawn as typed
    save_literal(fig, Path("chart.png"), dpi=110)

matplotlib is imported inside the functions: importing the report stays light (see :mod:`.charts`).
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from matplotlib.axis import Axis
    from matplotlib.figure import Figure
    from matplotlib.ticker import Formatter

#: rcParams in force while a report figure is drawn (ticks made during the draw read them).
LITERAL_RC = {"text.usetex": False}
#: Agg refuses a side over 2**16 px; a report figure keeps well under it (and under its memory).
MAX_SIDE_PX = 30_000


def escape_dollars(text: str) -> str:
    r"""``text`` such that mathtext draws it as written: every ``$`` becomes ``\$``, which matplotlib turns
    back into ``$`` for a string with no unescaped ``$`` -- an exact round trip, backslashes included."""
    return text.replace("$", r"\$")


@functools.cache
def _numeric_formatters() -> tuple[type[Formatter], ...]:
    """Formatters that print numbers (their mathtext is theirs, e.g. a log axis' powers of ten)."""
    from matplotlib import ticker

    return (ticker.ScalarFormatter, ticker.LogFormatter, ticker.PercentFormatter, ticker.LogitFormatter)


@functools.cache
def _literal_labels_class() -> type[Formatter]:
    """A formatter wrapping another one, its labels escaped (built on first use: matplotlib loads lazily)."""
    from matplotlib.ticker import Formatter

    class LiteralLabels(Formatter):
        """``inner``'s tick labels, drawn as written: ``set_xticks(ticks, labels)`` hands its strings
        to a FuncFormatter, and those strings come from the inputs."""

        def __init__(self, inner: Formatter) -> None:
            self.inner = inner

        def set_axis(self, axis: Axis | None) -> None:
            super().set_axis(axis)
            self.inner.set_axis(axis)

        def set_locs(self, locs: list[float]) -> None:
            self.inner.set_locs(locs)

        def __call__(self, x: float, pos: int | None = None) -> str:
            return escape_dollars(str(self.inner(x, pos)))

        def format_ticks(self, values: list[float]) -> list[str]:
            return [escape_dollars(str(v)) for v in self.inner.format_ticks(values)]

        def get_offset(self) -> str:
            return escape_dollars(str(self.inner.get_offset()))

    return LiteralLabels


def _literal_ticks(axis: Axis) -> None:
    """Tick labels of ``axis`` that are not numbers (strings from the inputs) drawn as written."""
    literal = _literal_labels_class()
    for formatter, setter in ((axis.get_major_formatter(), axis.set_major_formatter),
                              (axis.get_minor_formatter(), axis.set_minor_formatter)):
        if not isinstance(formatter, (literal, *_numeric_formatters())):
            setter(literal(formatter))


def make_literal(fig: Figure) -> None:
    """Turn off mathtext and TeX for every text of ``fig`` except a numeric axis' own tick labels."""
    from matplotlib.text import Text

    formatter_owned: set[int] = set()
    for ax in fig.axes:
        for axis in (ax.xaxis, ax.yaxis):
            _literal_ticks(axis)
            ticks = axis.get_major_ticks() + axis.get_minor_ticks()
            formatter_owned.update(id(t) for tick in ticks for t in (tick.label1, tick.label2))
            formatter_owned.add(id(axis.offsetText))
    for text in fig.findobj(Text):
        text.set_usetex(False)
        if id(text) not in formatter_owned:
            text.set_parse_math(False)


def literal_dpi(fig: Figure, dpi: float) -> float:
    """``dpi``, lowered where the figure would otherwise pass :data:`MAX_SIDE_PX` on a side."""
    side_in = max(fig.get_size_inches())
    return min(dpi, MAX_SIDE_PX / side_in) if side_in > 0 else dpi


def save_literal(fig: Figure, path: Path, dpi: float) -> Path:
    """Save ``fig`` as a PNG with every text literal (see the module's docstring); returns ``path``."""
    import matplotlib

    path.parent.mkdir(parents=True, exist_ok=True)
    make_literal(fig)
    with matplotlib.rc_context(LITERAL_RC):
        fig.savefig(path, dpi=literal_dpi(fig, dpi), facecolor="white")
    return path
