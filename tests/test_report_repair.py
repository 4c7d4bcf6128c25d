"""The report on A2A-MI runs (issue 22, item 4): the ``BERTScore (clean)`` column, the repair table per
mistake class, and runs over different instruction fields refused in one table unless split into groups
(``--group_by instruction_field``, which ``sweep`` always passes).

On hand-written run folders (:func:`helpers.write_run_folder`) with numbers that are exact in binary, so
every cell is asserted exactly.
"""

from __future__ import annotations

import csv
import io

import pytest

from helpers import read_results, run_cli, write_run_folder
from taravln_local.data import demo
from taravln_local.record import EpisodeRecord

# label -> (instruction_field, translator, per episode (SR, NE, ISR, bertscore_f1, _clean, _mistaken))
RUNS = {
    "T-araVLN (clean)": ("instruction", "on", [(1, 0.5, [2, 2], 0.75, None, None), (0, 4.0, [1, 3], 0.5, None, None)]),
    "off MIn": ("MIn", "off", [(0, 5.0, [0, 2], None, None, None), (0, 6.0, [0, 3], None, None, None)]),
    "text MIa": ("MIa", "on", [(0, 5.0, [0, 2], 0.5, 0.625, 0.5), (1, 1.0, [3, 3], 0.5, 0.75, 0.75)]),
    "imac MIn": ("MIn", "on", [(1, 0.5, [2, 2], 0.75, 0.875, 0.25), (1, 0.5, [3, 3], 0.75, 0.875, 0.5)]),
    "vision MIa": ("MIa", "on", [(1, 0.5, [2, 2], 0.75, 0.875, 0.5), (1, 1.0, [3, 3], 0.75, 0.875, 0.75)]),
}
EPISODES = (("farm_1", 2), ("farm_2", 3))  # (id, subtask count): one low, one high


def _records(field: str, rows: list[tuple]) -> list[EpisodeRecord]:
    out = []
    for (eid, count), (sr, ne, isr, f1, clean, mistaken) in zip(EPISODES, rows):
        mi = field != "instruction"
        out.append(EpisodeRecord(eid, "farm", SR=sr, NE=ne, ISR=isr, type="valid_stop", stop_t=5.0,
                                 subtask_count=count, subtask_count_source="label",
                                 before_instruction=f"{field} text of {eid}",
                                 clean_instruction=f"clean text of {eid}" if mi else None,
                                 after_instruction="a translation" if f1 is not None else None,
                                 bertscore_f1=f1, bertscore_f1_clean=clean, bertscore_f1_mistaken=mistaken))
    return out


@pytest.fixture(scope="module")
def folders(tmp_path_factory):
    base = tmp_path_factory.mktemp("repair")
    out = {}
    for i, (label, (field, translator, rows)) in enumerate(RUNS.items()):
        out[label] = write_run_folder(base / f"run{i}", _records(field, rows), hash=f"{i:016x}", label=label,
                                      instruction_field=field, translator=translator, model="replay")
    return out


def _csv(path) -> list[dict]:
    return list(csv.DictReader(io.StringIO(path.read_text())))


def _md(path) -> tuple[list[str], list[list[str]]]:
    lines = [ln for ln in path.read_text().splitlines() if ln.startswith("| ")]
    rows = [[c.strip() for c in ln.strip("|").split(" | ")] for ln in lines]
    return rows[0], rows[1:]


def test_two_instruction_fields_in_one_table_are_refused(folders, tmp_path):
    a, b = folders["T-araVLN (clean)"], folders["text MIa"]
    res = run_cli("report", "--inputs", a, b, "--output_path", tmp_path / "r", expect=2)
    assert res.err.strip().splitlines() == [
        f"error: --inputs mix instruction fields (instruction: {a}; MIa: {b}); runs that read different "
        "instructions are not comparable in one table -- pass --group_by instruction_field (a table per field) "
        "or report them separately"]
    assert not (tmp_path / "r").exists()


def test_one_field_needs_no_groups_and_gets_the_clean_column_and_the_repair_table(folders, tmp_path):
    out = tmp_path / "r"
    run_cli("report", "--inputs", folders["text MIa"], folders["vision MIa"], "--output_path", out)
    header, body = _md(out / "table_comparison.md")
    col = header.index("A2A BERTScore (clean)")
    assert [row[col] for row in body] == ["0.6875", "0.8750"]
    assert header.index("A2A (low) BERTScore (clean)") < header.index("A2A (high) BERTScore (clean)") < col
    rows = _csv(out / "table_comparison.csv")
    assert [(r["method"], r["all_bertscore_f1_clean"], r["low_bertscore_f1_clean"]) for r in rows] == \
           [("text MIa", "0.6875", "0.625"), ("vision MIa", "0.875", "0.875")]
    assert "BERTScore (clean): an A2A-MI run's translation" in (out / "table_comparison.md").read_text()
    assert [(r["instruction_field"], r["method"]) for r in _csv(out / "table_repair.csv")] == \
           [("MIa", "text MIa"), ("MIa", "vision MIa")]
    assert not list(out.glob("table_comparison_*"))


def test_a_report_without_a2a_mi_has_neither(folders, tmp_path):
    out = tmp_path / "r"
    run_cli("report", "--inputs", folders["T-araVLN (clean)"], "--output_path", out)
    assert "BERTScore (clean)" not in (out / "table_comparison.md").read_text()
    assert not list(out.glob("table_repair*")) and 'id="repair"' not in (out / "index.html").read_text()


def test_groups_split_the_method_tables_and_the_repair_table_spans_them(folders, tmp_path):
    out = tmp_path / "r"
    run_cli("report", "--inputs", *folders.values(), "--output_path", out, "--group_by", "instruction_field")
    # a comparison table per field, in instruction, MIa, MIn order, each with its own runs
    for field, labels in (("instruction", ["T-araVLN (clean)"]), ("MIa", ["text MIa", "vision MIa"]),
                          ("MIn", ["off MIn", "imac MIn"])):
        assert [r["method"] for r in _csv(out / f"table_comparison_{field}.csv")] == labels
        assert (out / f"table_comparison_{field}.md").read_text().startswith(f"# Table 1 -- comparison ({field})")
        assert [r["method"] for r in _csv(out / f"per_scene_{field}.csv")] == labels
        assert (out / f"table_comparison_{field}.tex").is_file()
    assert not (out / "table_comparison.md").exists()
    assert "BERTScore (clean)" not in (out / "table_comparison_instruction.md").read_text()
    assert [r["method"] for r in _csv(out / "table_paired_MIn.csv")] == ["imac MIn"]  # against its group's first
    assert not (out / "table_paired_instruction.csv").exists()  # one run: nothing to pair
    # only MIn holds an ablation (the translator off beside on); it shows the clean BERTScore too
    assert [(r["method"], r["all_bertscore_f1_clean"]) for r in _csv(out / "table_ablation_MIn.csv")] == \
           [("off MIn", ""), ("imac MIn", "0.875")]
    assert (out / "ablation_MIn.png").is_file() and not list(out.glob("table_ablation_MIa*"))

    # the repair table: by mistake class, then input order; every number the results.json one
    rows = _csv(out / "table_repair.csv")
    assert [(r["index"], r["instruction_field"], r["method"]) for r in rows] == \
           [("1", "MIa", "text MIa"), ("2", "MIa", "vision MIa"), ("3", "MIn", "off MIn"), ("4", "MIn", "imac MIn")]
    expect = {"text MIa": ("0.625", "0.6875", "0.5"), "vision MIa": ("0.625", "0.875", "1.0"),
              "off MIn": ("", "", "0.0"), "imac MIn": ("0.375", "0.875", "1.0")}
    for r in rows:
        assert (r["all_bertscore_f1_mistaken"], r["all_bertscore_f1_clean"], r["all_SR"]) == expect[r["method"]]
        spans = read_results(folders[r["method"]])["intervals"]["all"]
        got = spans["bertscore_f1_clean"]
        assert r["all_bertscore_f1_clean_low"] == ("" if got is None else repr(got["low"]))
        assert (r["all_n"], r["all_aborted"]) == ("2", "0")
    header, body = _md(out / "table_repair.md")
    assert header[:6] == ["#", "Mistake", "Run", "BERTScore mistaken vs clean", "BERTScore translated vs clean", "SR"]
    assert [row[3:6] for row in body] == [["0.6250", "0.6875", "0.500"], ["0.6250", "0.8750", "1.000"],
                                         ["-", "-", "0.000"], ["0.3750", "0.8750", "1.000"]]
    tex_body = (out / "table_repair.tex").read_text().split("\\midrule", 1)[1]
    assert "\\textbf" not in tex_body and "\\underline" not in tex_body  # classes are no rivals: nothing ranked
    assert "1 & MIa & text MIa & 0.6250 & 0.6875 & 0.50 " in tex_body
    page = (out / "index.html").read_text()
    for anchor in ("comparison-instruction", "comparison-MIa", "comparison-MIn", "paired-MIa", "repair"):
        assert f'id="{anchor}"' in page, anchor


def test_an_unknown_group_key_is_refused(folders, tmp_path):
    res = run_cli("report", "--inputs", folders["text MIa"], "--output_path", tmp_path / "r",
                  "--group_by", "seed", expect=2)
    assert "--group_by" in res.err and not (tmp_path / "r").exists()


def test_a_sweep_over_the_demo_fields_groups_its_report(tmp_path):
    """The demo's MI oracle files, two fields and the clean instruction in one sweep: its report splits by field."""
    root = demo.ensure_demo_dataset(tmp_path / "cache")
    variants = "".join(f"""
[[variant]]
name = "oracle {field}"
model = "replay"
model_args = "responses={root / (demo.RESPONSES_FILE if field == 'instruction' else demo.MI_RESPONSES_FILE.format(field))}"
instruction_field = "{field}"
""" for field in ("instruction", "MIa", "MIv"))
    exp = tmp_path / "exp.toml"
    exp.write_text(f'dataset = "{root}"\noutput_path = "{tmp_path / "out"}"\nepisodes = "farm_1,forest_2"\n'
                   f'bertscore = "off"\n{variants}', encoding="utf-8")
    run_cli("sweep", "--config", exp)
    report = tmp_path / "out" / "report"
    for field in ("instruction", "MIa", "MIv"):
        rows = _csv(report / f"table_comparison_{field}.csv")
        assert [(r["method"], r["all_SR"]) for r in rows] == [(f"oracle {field}", "1.0")]
    assert [(r["instruction_field"], r["method"], r["all_bertscore_f1_mistaken"]) for r in
            _csv(report / "table_repair.csv")] == [("MIa", "oracle MIa", ""), ("MIv", "oracle MIv", "")]
