"""``report``: the paper's Section 4 -- Table 1, Table 2, Figure 3, Figure 4 -- from finished output folders.

Reads only each folder's ``results.json`` and ``samples_a2a.jsonl`` (and, for the episode timelines,
the frames of the dataset the run used, when it is still there): no model, no torch. Every number is
recomputed from the records with the aggregation that wrote ``results.json`` and must equal it.

    from taravln_local.report import build_report
    index = build_report([Path("out/random"), Path("out/tara")], Path("out/report"), episodes=["farm_1"])

    python -m taravln_local.eval report --inputs out/random out/tara --output_path out/report

``build_report`` raises :class:`~taravln_local.errors.UsageError` (one line) for inputs that cannot be
read, whose ``results.json`` disagrees with their records, or that mix protocols, variants or datasets.

Modules, one concept each: :mod:`.inputs` (read and check a folder), :mod:`.names` (what a run is
called), :mod:`.table_model` (a table as data; Markdown, CSV), :mod:`.tables` (the paper's tables),
:mod:`.paired_table` (runs against a baseline), :mod:`.latex`, :mod:`.html`, :mod:`.charts` (Figure 3, latency), :mod:`.episode_pick` (which
episodes), :mod:`.episode_source` (the dataset side), :mod:`.instruction_diff`, :mod:`.timeline` (Figure 4),
:mod:`.build` (all of it), :mod:`.report_command` (the CLI's ``ReportConfig``).
"""

from taravln_local.report.build import build_report

__all__ = ["build_report"]
