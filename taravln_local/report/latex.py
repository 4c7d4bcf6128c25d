"""A :class:`~.table_model.Table` as a LaTeX ``table`` fragment in the paper's booktabs layout.

The fragment drops into a paper with ``\\input{table_comparison.tex}`` and needs only
``\\usepackage{booktabs}``: grouped headers with ``\\multicolumn`` and ``\\cmidrule``, vertical rules
between the column groups as in the paper's Table 1, numbers rounded as the paper prints them, the
best value of each ranked column in bold and the second best underlined (ranked on the printed
value, so equal-looking numbers get equal marks), and the table's caption and notes in ``\\caption``.

    tex = to_latex(comparison_table(runs), label="tab:comparison", wide=True)
    tex.count("&") == (len(columns) - 1) * n_rows + header ampersands   # every row has every column
"""

from __future__ import annotations

from taravln_local.report.table_model import (
    Column,
    Table,
    column_groups,
    fmt_value,
    ranks,
)

_ESCAPES = {"\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "$": r"\$", "#": r"\#", "_": r"\_",
            "{": r"\{", "}": r"\}", "~": r"\textasciitilde{}", "^": r"\textasciicircum{}",
            "↑": r"$\uparrow$", "↓": r"$\downarrow$", "≥": r"$\geq$", "≤": r"$\leq$", "–": "--", "—": "---",
            "Δ": r"$\Delta$", "†": r"$^\dagger$"}
_ARROWS = {"max": r"$\uparrow$", "min": r"$\downarrow$"}


def escape(text: str) -> str:
    """Text as LaTeX reads it literally (``T-araVLN (replay:oracle_responses)`` -> ``...oracle\\_responses)``)."""
    return "".join(_ESCAPES.get(ch, ch) for ch in str(text))


def _head(c: Column) -> str:
    return rf"\textbf{{{escape(c.header)}}}" + _ARROWS.get(c.better or "", "")


def column_spec(cols: list[tuple[int, Column]]) -> str:
    """``rll ccc|ccc|ccc``: ``r`` for the index, ``l`` for text, ``c`` for numbers, ``|`` between groups."""
    parts, previous = [], None
    for _, c in cols:
        kind = "r" if c.key == "index" else ("c" if c.fmt or c.tex_fmt else "l")
        if c.group is not None and previous is not None and c.group != previous:
            parts.append("|")
        elif c.group is not None and previous is None and parts:
            parts.append(" ")
        parts.append(kind)
        previous = c.group
    return "".join(parts)


def _legend(marks: dict[int, dict[int, int]]) -> list[str]:
    ranked = [m for m in marks.values() if m]
    if not ranked:
        return []
    second = any(2 in m.values() for m in ranked)
    return ["Bold marks the best score" + (", underline the second best." if second else ".")]


def to_latex(table: Table, label: str, wide: bool = False) -> str:
    cols = table.visible("tex")
    marks = {i: ranks(table, i, c.tex_fmt or c.fmt) for i, c in cols}
    env = "table*" if wide else "table"
    lines = [f"% {table.name}.tex -- written by `python -m taravln_local.eval report`; needs \\usepackage{{booktabs}}",
             f"\\begin{{{env}}}[t]", "\\centering",
             f"\\caption{{{escape(' '.join([table.caption] + table.notes + _legend(marks)))}}}",
             f"\\label{{{label}}}", f"\\begin{{tabular}}{{{column_spec(cols)}}}", "\\toprule"]
    groups = column_groups(cols)
    if any(g for g, _, _ in groups):
        cells = []
        for g, first, last in groups:
            if g is None:
                cells += [""] * (last - first + 1)
            else:
                cells.append(rf"\multicolumn{{{last - first + 1}}}{{c}}{{\textbf{{{escape(g)}}}}}")
        lines.append(" & ".join(cells) + r" \\")
        lines.append(" ".join(rf"\cmidrule(lr){{{a}-{b}}}" for g, a, b in groups if g))
    lines.append(" & ".join(_head(c) for _, c in cols) + r" \\")
    lines.append("\\midrule")
    for r, row in enumerate(table.rows):
        cells = []
        for i, c in cols:
            text = escape(fmt_value(row[i], c.tex_fmt or c.fmt))
            rank = marks[i].get(r)
            cells.append(rf"\textbf{{{text}}}" if rank == 1 else rf"\underline{{{text}}}" if rank == 2 else text)
        lines.append(" & ".join(cells) + r" \\")
    lines += ["\\bottomrule", "\\end{tabular}", f"\\end{{{env}}}", ""]
    return "\n".join(lines)
