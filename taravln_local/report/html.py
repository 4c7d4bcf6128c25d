"""``index.html``: the whole report on one static page -- tables, charts, episode timelines.

The page is a single file with its CSS inline; images and table files are referenced by relative
links to the files beside it, so the folder can be zipped, mailed or opened from disk (``file://``)
with no server and nothing fetched from anywhere. Text is escaped, and a control or bidi-override
character (a model's U+202E, an escape sequence) is shown as ``\\u202e``, never obeyed (:func:`esc`). Tables are rendered from the same
:class:`~.table_model.Table` objects as the Markdown / CSV / LaTeX files (numbers as in the Markdown;
best value bold and second best underlined as in the LaTeX).

    html = render_page(title, [Section("Table 1", body_html), ...])
    referenced_files(html)   # every src= / href= target, for checking they exist
"""

from __future__ import annotations

import html
import re
from dataclasses import dataclass

from taravln_local.report.table_model import Column, Table, column_groups, fmt_value, ranks

CSS = """
body{font-family:-apple-system,"Segoe UI",Helvetica,Arial,sans-serif;margin:24px auto;max-width:1340px;
     color:#222;line-height:1.4;padding:0 16px}
h1{font-size:1.6em;margin-bottom:.2em} h2{border-bottom:1px solid #ddd;padding-bottom:.2em;margin-top:1.6em}
h3{margin-bottom:.3em}
table{border-collapse:collapse;margin:.6em 0;font-size:.84em}
th,td{padding:3px 6px;border-bottom:1px solid #e3e3e3;text-align:right;white-space:nowrap}
th{background:#f5f5f5} th.group{text-align:center;border-bottom:1px solid #bbb}
td.text,th.text{text-align:left} td.best{font-weight:bold} td.second{text-decoration:underline}
td.joined{white-space:normal;min-width:5.2em} td.text{white-space:normal;max-width:13em} .ci{display:inline-block;color:#555;font-size:.86em;font-weight:normal;white-space:nowrap}
.scroll{overflow-x:auto} .caption{color:#444;font-size:.9em;max-width:1100px}
.note{color:#8a5a00;font-size:.9em} .skip{color:#666;font-style:italic}
.files a{margin-right:1em} img{max-width:100%;border:1px solid #ddd;margin:.4em 0}
.instr{font-size:.92em;max-width:1200px;margin:.3em 0} del{background:#f6c6c0;text-decoration:line-through}
ins{background:#c6ecc0;text-decoration:none} code{background:#f3f3f3;padding:0 3px}
nav a{margin-right:1.1em}
"""


@dataclass
class Section:
    anchor: str
    title: str
    body: str  # HTML


#: characters a page must not hold raw: C0 controls but tab, newline and carriage return (whitespace in HTML),
#: DEL and the C1 controls, and the bidirectional embeddings, overrides and isolates (U+202A-U+202E,
#: U+2066-U+2069), which reorder the text after them -- a model's U+202E makes "txt.exe" read "exe.txt".
#: The marks a script needs (ZWJ, ZWNJ, LRM, RLM) and every printable character stay as they are.
_HIDDEN = re.compile("[\x00-\x08\x0b\x0c\x0e-\x1f\x7f-\x9f\u202a-\u202e\u2066-\u2069]")


def visible(text: str) -> str:
    r"""``text`` with each :data:`_HIDDEN` character written out as its escape, ``\u202e``: shown, not obeyed.

    >>> visible("left \u202eright\x1b[0m, \u0645\u0632\u0631\u0639\u0629")
    'left \\u202eright\\u001b[0m, مزرعة'
    """
    return _HIDDEN.sub(lambda m: f"\\u{ord(m.group()):04x}", text)


def esc(text: object) -> str:
    """Text for the page: HTML-escaped, and control and bidi-override characters (model answers, labels, folder
    names) made visible (:func:`visible`)."""
    return html.escape(visible(str(text)), quote=True)


def esc_attr(text: object) -> str:
    """A link target (``href`` / ``src``, ``id``): HTML-escaped only, so it still names the file or anchor."""
    return html.escape(str(text), quote=True)


def table_html(table: Table) -> str:
    """A table as HTML: a column ``beside`` another (an interval) goes into that column's cell, after its
    value (``0.630 [0.606, 0.654]``, wrapping below it when the page is narrow), so Table 1 fits 1,400 px."""
    shown = table.visible("html")
    attached: dict[str, list[tuple[int, Column]]] = {}
    for i, c in shown:
        if c.beside is not None:
            attached.setdefault(c.beside, []).append((i, c))
    cols = [(i, c) for i, c in shown if c.beside is None or c.beside not in {k.key for _, k in shown}]
    marks = {i: ranks(table, i, c.fmt) for i, c in cols}
    out = ['<div class="scroll"><table>']
    if any(c.group for _, c in cols):
        spans = [(group, last - first + 1) for group, first, last in column_groups(cols)]
        cells = [f'<th class="group" colspan="{n}">{esc(group)}</th>' if group else "<th></th>" * n
                 for group, n in spans]
        out.append("<tr>" + "".join(cells) + "</tr>")
    heads = "".join(f'<th class="{"" if c.fmt else "text"}">{esc(c.title)}</th>' for _, c in cols)
    out.append(f"<tr>{heads}</tr>")
    for r, row in enumerate(table.rows):
        tds = []
        for i, c in cols:
            rank = marks[i].get(r)
            klass = " ".join(x for x in ("" if c.fmt else "text", {1: "best", 2: "second"}.get(rank or 0, ""),
                                         "joined" if c.key in attached else "") if x)
            text = esc(fmt_value(row[i], c.fmt)) if c.fmt else breakable(fmt_value(row[i], c.fmt))
            more = [fmt_value(row[j], a.fmt) for j, a in attached.get(c.key, ()) if row[j] is not None]
            text += "".join(f' <span class="ci">{esc(m)}</span>' for m in more)
            tds.append(f'<td class="{klass}">{text}</td>' if klass else f"<td>{text}</td>")
        out.append("<tr>" + "".join(tds) + "</tr>")
    out.append("</table></div>")
    if table.caption:
        legend = " Bold: best; underlined: second best." if any(marks.values()) else ""
        out.append(f'<p class="caption">{esc(table.caption + legend)}</p>')
    out += [f'<p class="note">{esc(n)}</p>' for n in table.notes]
    return "\n".join(out)


_SEAM = re.compile(r"(?<=[:/_,.])(?=\S)")


def breakable(text: str) -> str:
    """Text escaped, with a line-break opportunity after ``:``, ``/``, ``_``, ``,`` and ``.`` so a long model
    id (``replay:oracle_responses``, ``Qwen/Qwen2.5-VL-7B-Instruct``) wraps at a seam, not mid-name."""
    return "<wbr>".join(esc(part) for part in _SEAM.split(text))


def files_html(files: list[str]) -> str:
    return '<p class="files">' + "".join(f'<a href="{esc_attr(f)}">{esc(f)}</a>' for f in files) + "</p>"


def image_html(src: str, alt: str) -> str:
    return f'<a href="{esc_attr(src)}"><img src="{esc_attr(src)}" alt="{esc(alt)}"></a>'


def diff_html(words: list[tuple[str, bool]], tag: str) -> str:
    return " ".join(f"<{tag}>{esc(w)}</{tag}>" if changed else esc(w) for w, changed in words)


def render_page(title: str, intro: str, sections: list[Section]) -> str:
    nav = " ".join(f'<a href="#{esc_attr(s.anchor)}">{esc(s.title)}</a>' for s in sections)
    body = "\n".join(f'<h2 id="{esc_attr(s.anchor)}">{esc(s.title)}</h2>\n{s.body}' for s in sections)
    return (f"<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">\n<title>{esc(title)}</title>\n"
            f"<style>{CSS}</style></head>\n<body>\n<h1>{esc(title)}</h1>\n{intro}\n<nav>{nav}</nav>\n{body}\n"
            "</body></html>\n")


_LINK = re.compile(r'(?:src|href)="([^"]*)"')


def referenced_files(page: str) -> list[str]:
    """Every ``src`` / ``href`` target that is not an in-page anchor (``#...``), unescaped."""
    return [html.unescape(m) for m in _LINK.findall(page) if not m.startswith("#")]
