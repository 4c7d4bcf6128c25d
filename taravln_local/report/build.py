"""``build_report``: every table, chart and timeline of a report, and the ``index.html`` that shows them.

The one entry point both ``python -m taravln_local.eval report`` and ``sweep`` (at its end) call.
It reads each input with :func:`~.inputs.read_input` (results.json checked against its records),
refuses inputs under different protocols, protocol variants or datasets, names the runs, and writes:

    table_comparison.{md,csv,tex}   Table 1 layout            per_scene.{md,csv}
    table_paired.{md,csv,tex}       each run against the baseline (``--baseline``), over the same episodes
    table_ablation.{md,csv,tex}     Table 2 layout (*)        latency.{md,png}  (png: runs with a profile)
    ablation.png                    Figure 3 layout (*)       episodes/<episode_id>.png  Figure 4 layout
    index.html                      all of the above

    table_repair.{md,csv,tex}       per A2A-MI mistake class: mistaken / translated vs clean BERTScore, SR (**)

(*) only when the inputs hold an ablation (two principle sets, the translator off counting as one);
otherwise ``index.html`` says it was skipped and why. The paired table needs two inputs; one over a
different episode set than the baseline is left out of it with one line (:mod:`.paired_table`).
(**) only when some input read an A2A-MI field (``--instruction_field``).

Runs that read different instruction fields are refused in one table; ``group_by="instruction_field"``
(``report --group_by``, and ``sweep`` always) writes the method tables -- comparison, paired, ablation,
per scene -- once per field instead, each named for it (``table_comparison_MIa.md``, ``ablation_MIa.png``);
the repair table, latency and the timelines cover every run. With one field the files are as ungrouped.

    index = build_report([Path("out/random"), Path("out/agrivln"), Path("out/tara")], Path("out/report"))
    index.name   # 'index.html'
"""

from __future__ import annotations

import logging
import re
from dataclasses import replace
from datetime import datetime, timezone
from pathlib import Path

from taravln_local.errors import UsageError
from taravln_local.report import charts, html, latex, tables
from taravln_local.report.episode_pick import pick_episodes
from taravln_local.report.inputs import RunInput, check_comparable, instruction_groups, read_inputs
from taravln_local.report.instruction_diff import diff_words
from taravln_local.report.paired_table import paired_table, pick_baseline
from taravln_local.report.report_folder import claim_report_folder
from taravln_local.report.table_model import Table, to_csv, to_markdown
from taravln_local.report.timeline import draw_timeline

log = logging.getLogger(__name__)
INDEX = "index.html"
_SAFE = re.compile(r"[^A-Za-z0-9_.-]")


def episode_file(episode_id: str) -> str:
    """``episodes/<id>.png`` with an id that cannot leave the folder (records are data, not paths)."""
    name = _SAFE.sub("_", episode_id).lstrip(".") or "episode"
    return f"episodes/{name}.png"


def _write(out: Path, name: str, text: str) -> str:
    (out / name).write_text(text, encoding="utf-8")
    return name


def _table_files(out: Path, table: Table, tex_label: str | None, wide: bool = False) -> list[str]:
    files = [_write(out, f"{table.name}.md", f"# {table.title}\n\n{to_markdown(table)}"),
             _write(out, f"{table.name}.csv", to_csv(table))]
    if tex_label:
        files.append(_write(out, f"{table.name}.tex", latex.to_latex(table, tex_label, wide)))
    return files


def _check_output(out: Path, runs: list[RunInput]) -> None:
    try:
        target = out.resolve()
    except OSError as exc:
        raise UsageError(f"--output_path {out}: {exc.strerror or exc}") from None
    for r in runs:
        if r.path.resolve() == target:
            raise UsageError(f"--output_path {out} is the input folder {r.path}: a report goes into a folder "
                             f"of its own (e.g. {r.path / 'report'})")


def build_report(inputs: list[Path], output_path: Path, episodes: list[str] | None = None,
                 baseline: str | None = None, group_by: str | None = None) -> Path:
    """Write the report of ``inputs`` into ``output_path``; returns the path of its ``index.html``.
    ``baseline`` names the paired table's baseline row (default: the first input); ``group_by``
    (``instruction_field``) splits the method tables into one per instruction field the runs read."""
    charts.require_matplotlib()
    return write_report(read_inputs([Path(p) for p in inputs]), output_path, episodes, baseline, group_by)


def write_report(runs: list[RunInput], output_path: Path, episodes: list[str] | None = None,
                 baseline: str | None = None, group_by: str | None = None) -> Path:
    """:func:`build_report` for inputs already read with :func:`~.inputs.read_inputs`."""
    charts.require_matplotlib()
    check_comparable(runs)
    groups = instruction_groups(runs, group_by)  # runs over different instructions: refused unless split
    tables.assign_names(runs)
    base = pick_baseline(runs, baseline)  # an unknown label is refused before anything is written
    out = Path(output_path)
    _check_output(out, runs)
    claim_report_folder(out)  # a fresh set: an earlier report's files go; a folder holding others is refused
    sections = []
    for field, members in groups:
        sections += _method_sections(out, members, base if base in members else members[0], field)
    repair_rows = tables.repair_rows(runs)
    if repair_rows:
        repair = tables.repair_table(repair_rows)
        files = _table_files(out, repair, "tab:repair")
        sections.append(html.Section("repair", "Repair of A2A-MI mistakes",
                                     html.table_html(repair) + html.files_html(files)))

    latency = tables.latency_table(runs)
    files = [_write(out, "latency.md", f"# {latency.title}\n\n{to_markdown(latency)}")]
    chart_path = charts.latency_chart(runs, out / "latency.png")
    body = html.table_html(latency) + html.files_html(files)
    body += (html.image_html(chart_path.name, "latency chart") if chart_path is not None else
             '<p class="skip">No chart: no input has a profile (folders written by <code>score</code>).</p>')
    sections.append(html.Section("latency", "Latency", body))

    sections.append(html.Section("episodes", "Episode timelines", _episodes(out, runs, episodes)))
    intro = _intro(runs)
    index = out / INDEX
    index.write_text(html.render_page("T-araVLN report", intro, sections), encoding="utf-8")
    return index


def _in_group(table: Table, field: str | None) -> Table:
    """``table`` as one instruction field's (``table_comparison_MIa``, "... (MIa)"); as it is when ungrouped."""
    if field is None:
        return table
    return replace(table, name=f"{table.name}_{_slug(field)}", title=f"{table.title} ({field})")


def _slug(field: str) -> str:
    return _SAFE.sub("_", field).lstrip(".") or "field"


def _method_sections(out: Path, runs: list[RunInput], base: RunInput, field: str | None) -> list[html.Section]:
    """Tables 1 and 2, the paired table and the per-scene table of ``runs``: the runs of one instruction field
    (``field``; None: the report is not split)."""
    suffix = "" if field is None else f" ({field})"
    tag = "" if field is None else f"-{_slug(field)}"  # in anchors and LaTeX labels
    sections = []
    comparison = _in_group(tables.comparison_table(runs), field)
    files = _table_files(out, comparison, f"tab:comparison{tag}", wide=True)
    sections.append(html.Section(f"comparison{tag}", f"Table 1 -- comparison{suffix}",
                                 html.table_html(comparison) + html.files_html(files)))

    sections.append(_paired_section(out, runs, base, field))

    ablation_rows = tables.ablation_runs(runs)
    if ablation_rows:
        ablation = _in_group(tables.ablation_table(ablation_rows), field)
        files = _table_files(out, ablation, f"tab:ablation{tag}")
        chart_name = "ablation.png" if field is None else f"ablation_{_slug(field)}.png"
        chart = charts.ablation_chart(ablation_rows, out / chart_name).name
        body = html.table_html(ablation) + html.files_html(files) + html.image_html(chart, "ablation chart")
    else:
        body = ('<p class="skip">Skipped: Table 2 and its chart need runs with different principle sets (the '
                "translator off counts as one), and these inputs hold only one.</p>")
        log.info("no ablation among the inputs%s: table_ablation and ablation.png skipped", suffix)
    sections.append(html.Section(f"ablation{tag}", f"Table 2 / Figure 3 -- translation principles{suffix}", body))

    scenes = _in_group(tables.per_scene_table(runs), field)
    files = _table_files(out, scenes, None)
    sections.append(html.Section(f"scenes{tag}", f"Per scene{suffix}",
                                 html.table_html(scenes) + html.files_html(files)))
    return sections


def _paired_section(out: Path, runs: list[RunInput], baseline: RunInput, field: str | None = None) -> html.Section:
    suffix = "" if field is None else f" ({field})"
    anchor = "paired" if field is None else f"paired-{_slug(field)}"
    title = f"Paired comparison -- against {baseline.name}{suffix}"
    if len(runs) < 2:
        return html.Section(anchor, title, '<p class="skip">Skipped: a paired comparison needs two inputs.</p>')
    table, refused = paired_table(runs, baseline)
    if table is None:  # every other input covers different episodes: nothing to pair, and said so
        body = "".join(f'<p class="note">{html.esc(line)}</p>' for line in refused)
        return html.Section(anchor, title, body)
    table = _in_group(table, field)
    files = _table_files(out, table, "tab:" + anchor, wide=True)
    return html.Section(anchor, title, html.table_html(table) + html.files_html(files))


def _episodes(out: Path, runs: list[RunInput], episodes: list[str] | None) -> str:
    picks = pick_episodes(runs, episodes)
    if not picks:
        return '<p class="skip">No episode with decisions among the inputs.</p>'
    how = ("as asked (--episodes)" if episodes else
           "the episodes where two runs disagree most (SR, then NE, then actions)" if len(runs) > 1 else
           "the run's worst episodes (lowest SR, then highest NE)")
    parts = [f"<p>{html.esc(how[0].upper() + how[1:])}. A and B name the runs compared in each figure.</p>"]
    for eid, pair in picks:
        rel = episode_file(eid)
        _, note = draw_timeline(eid, pair, out / rel)
        who = "; ".join(f"{'AB'[i]}: {r.name}" for i, r in enumerate(pair))
        parts.append(f"<h3>{html.esc(eid)}</h3><p>{html.esc(who)}</p>")
        if note:
            parts.append(f'<p class="note">{html.esc(note)}</p>')
        parts.append(html.image_html(rel, eid))
        parts.append(_instruction_html(eid, pair))
    return "\n".join(parts)


def _instruction_html(eid: str, pair: list[RunInput]) -> str:
    records = [r.by_id[eid] for r in pair]
    original = next((rec.before_instruction for rec in records if rec.before_instruction), None)
    if not original:
        return ""
    rows = []
    translated = [(i, rec.after_instruction) for i, rec in enumerate(records) if rec.after_instruction]
    if not translated:
        return f'<p class="instr"><b>Instruction:</b> {html.esc(original)} <i>(no translation)</i></p>'
    for i, after in translated:
        before_words, after_words = diff_words(original, after)
        rows.append(f'<p class="instr"><b>Original</b> (vs {"AB"[i]}): {html.diff_html(before_words, "del")}</p>'
                    f'<p class="instr"><b>{"AB"[i]} translated:</b> {html.diff_html(after_words, "ins")}</p>')
    return "\n".join(rows)


def _intro(runs: list[RunInput]) -> str:
    when = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    rows = "".join(
        f"<tr><td class=\"text\">{html.esc(r.name)}</td><td class=\"text\"><code>{html.esc(r.path)}</code></td>"
        f"<td class=\"text\"><code>{html.esc(r.config.hash)}</code></td>"
        f"<td>{html.esc(r.results.n_samples.effective)}</td>"
        f"<td>{html.esc(r.results.n_samples.aborted)}</td></tr>" for r in runs)
    protocol = tables.protocol_text(runs)
    return (f"<p>{html.esc(tables.dataset_text(runs).capitalize())}; {html.esc(protocol)}. Every score and "
            f"count was recomputed from each folder's <code>samples_a2a.jsonl</code> and equals its "
            "<code>results.json</code>, whose protocol labels were checked against the records; the latency "
            "figures are copied from each profile (timings cannot be recomputed). "
            f"Written {html.esc(when)}.</p>"
            "<table><tr><th class=\"text\">run</th><th class=\"text\">folder</th><th class=\"text\">config hash</th>"
            f"<th>scored</th><th>aborted</th></tr>{rows}</table>")
