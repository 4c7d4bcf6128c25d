"""``report`` fed hostile but valid inputs (issue 19, items 1, 11 and 14).

What a model, a user's ``--label`` or a folder name can hold must reach the report's files as the
characters they are: never as matplotlib math (``$\\frac$`` used to crash ``savefig``, ``$10 to $20``
was drawn as math), never as a spreadsheet formula (``=HYPERLINK(...)`` in a CSV cell), never as raw
HTML in a Markdown table. And a valid but huge subtask list (300 or 3,000 items) draws a bounded
number of rows, so one timeline stays small and fast whatever the list's length.

Every figure is captured as ``report`` saves it (``Figure.savefig`` wrapped), so the tests look at
the very Text objects that were drawn, through the CLI and nothing private to the report.
"""

from __future__ import annotations

import csv
import io
import json
import re
import shutil
from pathlib import Path

import pytest

pytest.importorskip("matplotlib")
import matplotlib  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.text import Text  # noqa: E402

from taravln_local.data import demo  # noqa: E402
from taravln_local.eval.cli import main  # noqa: E402
from taravln_local.report.table_model import Column, Table, csv_value, to_csv, to_markdown  # noqa: E402

# Each breaks mathtext its own way ($_$, $^$, $\frac$ raise), or parses and is drawn as math ($10 to $20_000).
MATH = (r"$\frac$", "$_$", "$^$", "$10 to $20_000")
LABEL = r'=HYPERLINK("http://x.example") $\frac$ $_$ <script>alert(1)</script> | & $10 to $20_000'
BASE_LABEL = "@SUM(A1) $^$ -2+3 <b>bold</b>"
FOLDERS = ("+folder $_$ <i>", "-folder $^$ &amp;")
TRANSLATION = r"Turn right $\frac$ then $_$ walk $^$ to the barrel, $10 to $20_000 <script>x</script>"
INSTRUCTION = r"Um, $\frac$ turn $_$ right $^$ for $10 to $20_000, okay?"
FORMULA_START = tuple("=+-@\t\r")
# what a tick formatter of a numeric (log) axis draws as math -- ours, never a text from the inputs
NUMBER_MATH = re.compile(r"\$\\mathdefault\{[-−0-9.^{}\\times ]*\}\$")


def cli(*args: object) -> int:
    return main([str(a) for a in args])


@pytest.fixture
def figures(monkeypatch) -> list[Figure]:
    """Every figure ``report`` saves, in order, kept after ``savefig`` succeeded."""
    saved: list[Figure] = []
    original = Figure.savefig

    def keep(fig: Figure, *args, **kwargs):
        out = original(fig, *args, **kwargs)
        saved.append(fig)
        return out

    monkeypatch.setattr(Figure, "savefig", keep)
    return saved


def drawn(fig: Figure) -> list[tuple[str, object]]:
    """(the string drawn, how: False = as written, True = mathtext, "TeX") for every visible Text."""
    out = []
    for t in fig.findobj(Text):
        if t.get_visible() and t.get_text():
            out.append(t._preprocess_math(t.get_text()))
    return out


def _responses(stl_items: int | None = None) -> dict:
    out = demo.demo_replay_responses(demo.ensure_demo_dataset())
    ep = out["farm_1"]
    ep["translator"] = f"<thought> hostile </thought>\n<after_instruction> {TRANSLATION} </after_instruction>"
    if stl_items:
        items = [{"step": i, "subtask": f"step {i}", "start_condition": "always" if i == 1 else f"after {i - 1}",
                  "end_condition": f"done {i}"} for i in range(1, stl_items + 1)]
        ep["stl"] = f"<thought> many </thought>\n<subtask_list>\n{json.dumps(items)}\n</subtask_list>"
    return out


def _replay_run(folder: Path, responses: Path, *args: str) -> Path:
    assert cli("run", "--dataset", "demo", "--bertscore", "off", "--progress", "off", "--model", "replay",
               "--model_args", f"responses={responses}", "--output_path", folder, *args) == 0
    return folder


def _edit_record(folder: Path, episode_id: str, **fields: object) -> None:
    """Change fields ``report`` draws but does not score (instructions, state_log) in one record."""
    path = folder / "samples_a2a.jsonl"
    lines = path.read_text().splitlines()
    recs = [json.loads(x) for x in lines]
    for rec in recs:
        if rec["episode_id"] == episode_id:
            rec.update(fields)
    path.write_text("".join(json.dumps(r) + "\n" for r in recs))


@pytest.fixture(scope="module")
def hostile(tmp_path_factory) -> dict:
    """Three replay runs (two with the same hostile --label and principle set, told apart by their hostile
    folder names; one hostile translator-off baseline) and the original instruction of farm_1 made hostile."""
    base = tmp_path_factory.mktemp("hostile")
    responses = base / "responses.json"
    responses.write_text(json.dumps(_responses()))
    a = _replay_run(base / FOLDERS[0], responses, "--principles", "IR", "--label", LABEL)
    b = _replay_run(base / FOLDERS[1], responses, "--principles", "IR", "--label", LABEL)
    c = _replay_run(base / "baseline $\\frac$", responses, "--translator", "off", "--label", BASE_LABEL)
    for folder in (a, b, c):
        _edit_record(folder, "farm_1", before_instruction=INSTRUCTION)
    return {"base": base, "inputs": [a, b, c]}


def _report(hostile: dict, out: Path, relative: bool = False) -> None:
    """``relative``: name the inputs relative to their parent folder (the cwd), as a user in it would."""
    inputs = [Path(p.name) for p in hostile["inputs"]] if relative else hostile["inputs"]
    assert cli("report", "--inputs", *inputs, "--output_path", out, "--episodes", "farm_1") == 0


# ---------------------------------------------------------------------------- item 1: literal text
def _assert_literal(figs: list[Figure]) -> str:
    """Nothing from the inputs is drawn as math or TeX; returns every literal string drawn, joined."""
    literal = []
    for fig in figs:
        for text, how in drawn(fig):
            if how is False:
                literal.append(text)
            else:
                assert how is True and NUMBER_MATH.fullmatch(text), (text, how)
    return "\n".join(literal)


def test_hostile_text_is_drawn_as_written_in_every_chart_and_timeline(hostile, tmp_path, figures):
    _report(hostile, tmp_path / "rep")
    assert len(figures) == 3  # ablation, latency, one timeline
    ablation, latency, timeline = (_assert_literal([f]) for f in figures)
    for text in (ablation, latency):  # the run names: the labels, told apart by the folder names
        assert LABEL in text and all(f in text for f in FOLDERS)
    assert BASE_LABEL in latency  # Table 2's chart calls the translator-off row "Baseline"
    # the log axes' own tick labels are plain text too (``200 ms``, ``5k``: charts.readable_log_axis), never
    # printed as "$\mathdefault..."
    assert "mathdefault" not in latency and re.search(r"\d (s|ms|µs)\b", latency)
    joined = " ".join(timeline.split())  # the instructions are wrapped into lines, a word never split
    assert TRANSLATION in joined and INSTRUCTION in joined and LABEL in timeline
    for word in MATH:
        assert word in joined
    assert (tmp_path / "rep" / "episodes" / "farm_1.png").stat().st_size > 10_000


def test_a_usetex_matplotlibrc_does_not_turn_text_into_tex(hostile, tmp_path, figures):
    """A user's ``text.usetex: True`` would send every label through LaTeX: the report draws as written."""
    with matplotlib.rc_context({"text.usetex": True}):
        _report(hostile, tmp_path / "rep")
    assert len(figures) == 3
    for fig in figures:
        assert LABEL in _assert_literal([fig])


# ------------------------------------------------------------------- item 11: long subtask lists
def _states_axes(fig: Figure):
    [ax] = [ax for ax in fig.axes if ax.get_title(loc="left").startswith("subtask states")]
    return ax


@pytest.fixture(scope="module")
def long_list(tmp_path_factory) -> Path:
    """A run whose farm_1 has a valid faithful subtask list of 300 items (the decisions move NO.1 and 2)."""
    base = tmp_path_factory.mktemp("long")
    responses = base / "responses.json"
    responses.write_text(json.dumps(_responses(stl_items=300)))
    folder = _replay_run(base / "run", responses, "--episodes", "farm_1")
    rec = json.loads((folder / "samples_a2a.jsonl").read_text().splitlines()[0])
    assert rec["status"] == "ok" and rec["subtask_count_stl"] == 300
    assert len(rec["state_log"][0]["subtask_list"]) == 300
    return folder


def _with_subtasks(folder: Path, n: int, tmp_path: Path) -> Path:
    """A copy whose farm_1 state_log holds ``n`` subtasks (``report`` draws it, nothing scores it)."""
    if n == 300:
        return folder
    copy = tmp_path / f"run{n}"
    shutil.copytree(folder, copy)
    log = [{"time": t, "subtask_list": [{"step": i, "subtask": f"s{i}", "state": state(i)} for i in range(1, n + 1)]}
           for t, state in (("0'0", lambda i: "pending"), ("1'0", lambda i: "doing" if i == 1 else "pending"),
                            ("3'0", lambda i: "done" if i == 1 else "doing" if i == n else "pending"))]
    _edit_record(copy, "farm_1", state_log=log)
    return copy


@pytest.mark.parametrize("n", [300, 3000])
def test_a_long_subtask_list_draws_a_bounded_number_of_rows(long_list, tmp_path, figures, n):
    from taravln_local.report import timeline

    folder = _with_subtasks(long_list, n, tmp_path)
    assert cli("report", "--inputs", folder, "--output_path", tmp_path / "rep", "--episodes", "farm_1") == 0
    [fig] = [f for f in figures if any(ax.get_title(loc="left").startswith("subtask states") for ax in f.axes)]
    ax = _states_axes(fig)
    rows = [t.get_text() for t in ax.get_yticklabels()]
    assert len(rows) == timeline.MAX_STATE_ROWS + 1, rows  # the rows kept, then one "+N more"
    assert rows[-1] == f"A +{n - timeline.MAX_STATE_ROWS} more"
    changed = (1, 2) if n == 300 else (1, n)  # the subtasks whose state changed are kept
    assert all(f"A subtask {i}" in rows for i in changed), rows
    assert len(ax.collections) <= len(STATE_KINDS) * timeline.MAX_STATE_ROWS  # one collection per row and state
    width, height = fig.get_size_inches() * fig.dpi
    assert width <= 1600 and height <= 2600, (width, height)


STATE_KINDS = ("pending", "doing", "done")


def test_a_huge_instruction_draws_a_bounded_number_of_lines(long_list, tmp_path, figures):
    """An original instruction of 40,000 words (a dataset's JSON may hold megabytes) stays far under Agg's limit."""
    from taravln_local.report import timeline

    copy = tmp_path / "run"
    shutil.copytree(long_list, copy)
    _edit_record(copy, "farm_1", before_instruction=" ".join(["word"] * 40_000))
    assert cli("report", "--inputs", copy, "--output_path", tmp_path / "rep", "--episodes", "farm_1") == 0
    fig = figures[-1]
    width, height = fig.get_size_inches() * fig.dpi
    assert height <= 2600 + timeline.MAX_TEXT_LINES * 20, height
    assert any("more lines" in text for text, _ in drawn(fig))


# ---------------------------------------------------------------------- item 14: CSV and Markdown
@pytest.mark.parametrize("value", ["=1+1", "+1+cmd", "-2+3", "@SUM(A1)", "\t=1", "\r=1", "-", "=", "-x"])
def test_a_text_cell_that_a_spreadsheet_would_run_is_quoted(value):
    cell = csv_value(value)
    if value == "-":  # the report's own "nothing here": not a formula, kept as it was
        assert cell == "-"
    else:
        assert cell == "'" + value


@pytest.mark.parametrize("value, cell", [(-0.5, "-0.5"), (-3, "-3"), ("-0.5", "-0.5"), ("+2", "+2"),
                                         ("1e-3", "1e-3"), (0.083, "0.083"), (None, ""), ("plain", "plain")])
def test_numbers_stay_numbers_in_csv(value, cell):
    assert csv_value(value) == cell


def test_markdown_cells_and_captions_hold_no_raw_html():
    t = Table("t", "T", [Column("method", "Method <b>"), Column("v", "v", fmt=".3f")],
              [["<script>alert(1)</script> | & x", -0.5]], caption="caption <img src=x onerror=y> & more",
              notes=["note <script>", "accuracy < 0.5"])
    md = to_markdown(t)
    assert "<script" not in md and "<img" not in md and "<b>" not in md
    assert "| &lt;script&gt;alert(1)&lt;/script&gt; \\| &amp; x | -0.500 |" in md
    assert "| Method &lt;b&gt; | v |" in md
    assert "accuracy < 0.5" in md  # a "<" that opens no tag is prose, kept as written


def test_no_report_csv_holds_a_formula_and_no_md_holds_raw_html(hostile, tmp_path, monkeypatch):
    out = tmp_path / "rep"
    monkeypatch.chdir(hostile["base"])  # the folder column then starts with the folder's name: "+folder ..."
    _report(hostile, out, relative=True)
    csvs = sorted(out.glob("*.csv"))
    assert {p.name for p in csvs} >= {"table_comparison.csv", "table_ablation.csv", "per_scene.csv"}
    for path in csvs:
        rows = list(csv.reader(io.StringIO(path.read_text(), newline="")))
        for row in rows[1:]:
            for cell in row:
                if cell.startswith(FORMULA_START) and cell != "-":
                    float(cell)  # only numbers may start so (-0.5); anything else would be a formula
    methods = [r["method"] for r in csv.DictReader(io.StringIO((out / "table_comparison.csv").read_text()))]
    assert "'" + LABEL + " / " + FOLDERS[0] in methods, methods
    folders = [r["folder"] for r in csv.DictReader(io.StringIO((out / "table_ablation.csv").read_text()))]
    assert {"'" + FOLDERS[0], "'" + FOLDERS[1]} <= set(folders), folders
    for path in sorted(out.glob("*.md")):
        text = path.read_text()
        assert "<script" not in text and "<b>" not in text and "<i>" not in text, path.name
    assert "&lt;script&gt;alert(1)&lt;/script&gt; \\| &amp;" in (out / "table_comparison.md").read_text()


# ------------------------------------------------- issue 19 items 8, 9, 10, 13: what report checks, owns and refuses
@pytest.fixture(scope="module")
def random_run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("report_checks") / "random"
    assert cli("run", "--dataset", "demo", "--model", "random", "--bertscore", "off", "--progress", "off",
               "--output_path", out) == 0
    return out


def _edited(random_run: Path, tmp_path: Path, edit=None, record_edit=None) -> Path:
    run = tmp_path / "run"
    shutil.copytree(random_run, run, ignore=shutil.ignore_patterns(".taravln*"))
    if edit is not None:
        data = json.loads((run / "results.json").read_text())
        edit(data)
        (run / "results.json").write_text(json.dumps(data))
    if record_edit is not None:
        lines = (run / "samples_a2a.jsonl").read_text().splitlines()
        rec = json.loads(lines[0])
        record_edit(rec)
        (run / "samples_a2a.jsonl").write_text("\n".join([json.dumps(rec)] + lines[1:]) + "\n")
    return run


def _only_error(capsys) -> str:
    err = [line for line in capsys.readouterr().err.splitlines() if line.startswith("error: ")]
    assert len(err) == 1, err
    return err[0]


def test_a_faithful_folder_relabelled_corrected_is_refused(random_run, tmp_path, capsys):
    """Item 8. Was: config.protocol was never compared with the records', so the folder joined corrected tables."""
    run = _edited(random_run, tmp_path, lambda d: d["config"].update(protocol="corrected"))
    assert cli("report", "--inputs", run, "--output_path", tmp_path / "rep") == 2
    assert "config.protocol: 'corrected' in results.json, 'faithful' in the record of" in _only_error(capsys)


@pytest.mark.parametrize("key, value, words", [("unsplit", 7, "unsplit: 7"), ("limit", 3, "n-samples.limit: 3")])
def test_unsplit_and_the_limit_are_checked_not_copied(random_run, tmp_path, capsys, key, value, words):
    """Item 8. Was: both were printed as the file held them."""
    def edit(d):
        (d if key == "unsplit" else d["n-samples"])[key] = value
    assert cli("report", "--inputs", _edited(random_run, tmp_path, edit), "--output_path", tmp_path / "rep") == 2
    assert words in _only_error(capsys)


@pytest.mark.parametrize("value", [-1.0, float("nan"), 1e308, float("inf")])
def test_an_impossible_profile_time_is_shown_as_unknown_and_labelled_as_copied(random_run, tmp_path, capsys, value):
    """Items 8 and 9. Was: p50 -1.0 printed; NaN or 1e308 made the latency chart raise (exit 1)."""
    def edit(d):
        d["profile"]["decide"]["latency_s"]["p50"] = value
        d["profile"]["wall_s"] = value
    out = tmp_path / "rep"
    assert cli("report", "--inputs", _edited(random_run, tmp_path, edit), "--output_path", out) == 0
    assert "profile values no run writes are shown as unknown: decide.latency_s.p50, wall_s" in capsys.readouterr().err
    row = [line for line in (out / "latency.md").read_text().splitlines() if line.startswith("| Random")]
    assert len(row) == 1 and "-1" not in row[0] and "nan" not in row[0].lower() and "inf" not in row[0].lower()
    assert "Copied from each results.json's profile" in (out / "latency.md").read_text()
    assert "latency figures are copied" in (out / "index.html").read_text()


@pytest.mark.parametrize("edit, words", [
    (lambda d: d["profile"]["decide"].update(calls=-4), "profile.decide.calls is -4"),
    (lambda d: d["profile"]["decide"].update(calls="many"), "profile.decide.calls must be an integer"),
    (lambda d: d.update(aborted={"a": 1}), "aborted must be a list"),
])
def test_a_profile_or_block_of_the_wrong_shape_is_one_line(random_run, tmp_path, capsys, edit, words):
    assert cli("report", "--inputs", _edited(random_run, tmp_path, edit), "--output_path", tmp_path / "rep") == 2
    assert words in _only_error(capsys)


@pytest.mark.parametrize("ne", [float("inf"), "far", [1, 2]])
def test_a_record_with_an_impossible_ne_is_one_line(random_run, tmp_path, capsys, ne):
    """Item 9. Was: NE "far" was a TypeError traceback."""
    run = _edited(random_run, tmp_path, record_edit=lambda r: r.update(NE=ne))
    assert cli("report", "--inputs", run, "--output_path", tmp_path / "rep") == 2
    _only_error(capsys)


def test_a_consistent_older_folder_with_a_nan_bertscore_is_not_refused_as_nan_vs_nan(random_run, tmp_path):
    """Item 9. Was: `results.all.bertscore_f1: nan in results.json, nan from the records`."""
    from taravln_local.outputs.samples import SamplesFile
    from taravln_local.protocol.aggregate import aggregate
    from taravln_local.report.inputs import first_difference
    assert first_difference(float("nan"), float("nan")) is None and first_difference(1, float("nan")) is not None
    run = _edited(random_run, tmp_path, record_edit=lambda r: r.update(bertscore_f1=float("nan")))
    records = list(SamplesFile(run / "samples_a2a.jsonl").records())
    data = json.loads((run / "results.json").read_text())
    data["results"] = aggregate(records, "auto")["results"]  # what the records say: a NaN mean
    for key in ("intervals", "interval_method"):  # written before intervals existed
        data.pop(key)
    (run / "results.json").write_text(json.dumps(data))
    assert cli("report", "--inputs", run, "--output_path", tmp_path / "rep") == 0


def test_a_reused_report_folder_gets_a_fresh_set_and_a_foreign_folder_is_refused(random_run, tmp_path, capsys):
    """Item 10. Was: an old table_ablation.*, ablation.png and episode PNGs stayed beside a new index.html."""
    out = tmp_path / "rep"
    out.mkdir()
    for name in ("table_ablation.md", "table_ablation.csv", "ablation.png", "index.html"):
        (out / name).write_text("stale")
    (out / "episodes").mkdir()
    (out / "episodes" / "old_episode.png").write_text("stale")
    assert cli("report", "--inputs", random_run, "--output_path", out) == 0
    assert not (out / "table_ablation.md").exists() and not (out / "ablation.png").exists()
    assert not (out / "episodes" / "old_episode.png").exists() and (out / "index.html").read_text() != "stale"
    assert cli("report", "--inputs", random_run, "--output_path", out) == 0  # its own set, again
    foreign = tmp_path / "foreign"
    shutil.copytree(random_run, foreign, ignore=shutil.ignore_patterns(".taravln*"))
    before = sorted(p.name for p in foreign.iterdir())
    assert cli("report", "--inputs", random_run, "--output_path", foreign) == 2
    assert "which a report does not write" in _only_error(capsys)
    assert sorted(p.name for p in foreign.iterdir()) == before


def test_a_report_output_path_on_a_file_below_one_or_300_characters_long_is_one_line(random_run, tmp_path, capsys):
    """Item 13. Was: ENAMETOOLONG / ENOTDIR tracebacks."""
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    for out, words in ((a_file, "is a file"), (a_file / "below", "Not a directory"),
                       (tmp_path / ("r" * 300), "File name too long")):
        assert cli("report", "--inputs", random_run, "--output_path", out) == 2
        assert words in _only_error(capsys)
