"""What a report accepts from a folder, and what it writes from a model's text (issue 29, items 7 and 11, and
the HTML part of its "Also" list).

A hand-edited folder whose ``results.json`` (and ``intervals``) were re-made from its records agrees with
them number for number; what it must not do is put an impossible score in a table (NE -1e300, ISR [5, 2])
or crash the paired table after Table 1 was written. Each is one line and exit 2 before the report folder
exists, or -- a NaN BERTScore of an older folder, which is the records' own -- a paired table as usual.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

pytest.importorskip("matplotlib")

from taravln_local.eval.cli import main  # noqa: E402
from taravln_local.outputs.results import interval_blocks  # noqa: E402
from taravln_local.outputs.samples import SamplesFile  # noqa: E402
from taravln_local.protocol.aggregate import aggregate  # noqa: E402
from taravln_local.record import EpisodeRecord  # noqa: E402
from taravln_local.report.inputs import read_input  # noqa: E402
from taravln_local.report.paired_table import paired_table  # noqa: E402
from taravln_local.report.record_check import record_problem  # noqa: E402


def cli(*args: object) -> int:
    return main([str(a) for a in args])


@pytest.fixture(scope="module")
def random_run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("plausible") / "random"
    assert cli("run", "--dataset", "demo", "--model", "random", "--bertscore", "off", "--progress", "off",
               "--output_path", out) == 0
    return out


def _consistent(random_run: Path, folder: Path, record_edit, intervals: bool) -> Path:
    """A copy of ``random_run`` whose first record is edited and whose results.json is re-made from the
    records, so the folder agrees with itself; ``intervals=False``: an older folder, written before them."""
    shutil.copytree(random_run, folder, ignore=shutil.ignore_patterns(".taravln*"))
    samples = folder / "samples_a2a.jsonl"
    lines = samples.read_text().splitlines()
    first = json.loads(lines[0])
    record_edit(first)
    samples.write_text("\n".join([json.dumps(first)] + lines[1:]) + "\n")
    records = list(SamplesFile(samples).records())
    data = json.loads((folder / "results.json").read_text())
    data["results"] = aggregate(records, "auto")["results"]
    for key in ("intervals", "interval_method"):
        data.pop(key)
    if intervals:
        data.update(interval_blocks(records, "auto"))
    (folder / "results.json").write_text(json.dumps(data))
    return folder


def _only_error(capsys) -> str:
    err = [line for line in capsys.readouterr().err.splitlines() if line.startswith("error: ")]
    assert len(err) == 1, err
    return err[0]


# ------------------------------------------------------------------ item 7: the paired table of an older folder
def test_the_paired_table_of_an_older_folder_with_a_nan_bertscore_is_written(random_run, tmp_path):
    """Item 7. Was: NonFiniteValue traceback (exit 1) after table_comparison.* were written."""
    older = _consistent(random_run, tmp_path / "older", lambda r: r.update(bertscore_f1=float("nan")), False)
    for inputs in ((random_run, older), (older, random_run)):  # the NaN in the baseline or in the row
        out = tmp_path / f"rep_{inputs[0].name}"
        assert cli("report", "--inputs", *inputs, "--output_path", out) == 0
        rows = [line for line in (out / "table_paired.md").read_text().splitlines() if line.startswith("| ")]
        assert len(rows) == 2 and rows[1].startswith("| Random / ") and "| 12 |" in rows[1]  # every demo episode
        assert (out / "index.html").is_file()


@pytest.mark.parametrize("edit, words", [
    (lambda r: r.update(NE=float("nan")), "forest_2: NE is nan; NE is a distance from 0 to 10,000 m"),
    (lambda r: r.update(SR=0.5), "forest_2: SR is 0.5; SR is 0 or 1"),
])
def test_an_older_folder_with_a_nan_ne_or_an_sr_of_one_half_is_one_line_alone_and_paired(random_run, tmp_path,
                                                                                         capsys, edit, words):
    """Item 7. Was: accepted alone with a warning, a NonFiniteValue traceback in the paired table."""
    older = _consistent(random_run, tmp_path / "older", edit, False)
    for inputs in ((older,), (random_run, older), (older, random_run)):
        out = tmp_path / "rep"
        assert cli("report", "--inputs", *inputs, "--output_path", out) == 2
        assert words in _only_error(capsys)
        assert not out.exists()


def test_a_pair_no_delta_can_be_made_of_is_a_refused_line_of_the_paired_table(random_run, tmp_path):
    """Item 7, a caller of its own past ``read_input``: the input is refused for the table, nothing raises."""
    base, other = read_input(random_run), read_input(random_run)
    other.name, base.name = "B", "A"
    other.records[0].SR = 2
    table, refused = paired_table([base, other], base)
    assert table is None
    assert refused == ["B (B) against the baseline A (A): forest_2: SR is 2; SR must be 0 or 1"]


# ------------------------------------------------------------------ item 11: impossible values, consistently edited
@pytest.mark.parametrize("edit, words", [
    (lambda r: r.update(NE=-1e300), "forest_2: NE is -1e+300; NE is a distance from 0 to 10,000 m"),
    (lambda r: r.update(NE=10_000.5), "forest_2: NE is 10000.5; NE is a distance from 0 to 10,000 m"),
    (lambda r: r.update(ISR=[5, 2]), "forest_2: ISR is [5, 2]; ISR is [done, total], two integers with 0 <= done"),
    (lambda r: r.update(ISR=[-3, -1]), "forest_2: ISR is [-3, -1]; ISR is [done, total]"),
    (lambda r: r.update(ISR=[0, -1]), "forest_2: ISR is [0, -1]; ISR is [done, total]"),
    (lambda r: r.update(ISR=[0.5, 2]), "forest_2: ISR is [0.5, 2]; ISR is [done, total]"),
])
def test_a_consistent_folder_with_an_impossible_ne_or_isr_is_one_line(random_run, tmp_path, capsys, edit, words):
    """Item 11. Was: exit 0, NE -1.7e299 in Table 1, ISR 1.09 with an interval to 1.75."""
    run = _consistent(random_run, tmp_path / "run", edit, True)
    out = tmp_path / "rep"
    assert cli("report", "--inputs", run, "--output_path", out) == 2
    line = _only_error(capsys)
    assert line.startswith(f"error: --inputs {run}: samples_a2a.jsonl: ") and words in line
    assert not out.exists()


def test_the_scores_a_scorer_writes_pass_and_the_faithful_empty_no_stop_is_one_of_them():
    """Item 11: the check is what the scorers can write, no narrower -- the faithful Q14 [-1, 0] included."""
    def rec(**kw) -> EpisodeRecord:
        return EpisodeRecord("farm_1", "farm", **{"SR": 0, "NE": 0, "ISR": [0, 0], "type": "no_stop",
                                                   "protocol": "faithful", **kw})
    for ok in (rec(), rec(ISR=[-1, 0]), rec(SR=1, NE=1.999, ISR=[3, 3], type="valid_stop"),
               rec(NE=10_000.0), rec(bertscore_f1=float("nan")), rec(bertscore_f1=-0.3)):
        assert record_problem(ok) is None, ok
    assert "ISR is [-1, 0]" in record_problem(rec(ISR=[-1, 0], protocol="corrected"))
    assert "ISR is [-1, 0]" in record_problem(rec(ISR=[-1, 0], type="deviation"))
    assert "ISR is [True, 2]" in record_problem(rec(ISR=[True, 2], type="valid_stop"))
    assert "bertscore_f1 is inf" in record_problem(rec(bertscore_f1=float("inf")))
    assert record_problem(rec(status="aborted", SR=None, NE=None, ISR=None)) is None


# ------------------------------------------------------------------ Also: what index.html shows of a model's text
HIDDEN = {"\u202e": "\\u202e", "\u202c": "\\u202c", "\u2066": "\\u2066", "\x1b": "\\u001b", "\x07": "\\u0007",
          "\x00": "\\u0000", "\x7f": "\\u007f"}
SCRIPTS = "\u0645\u0632\u0631\u0639\u0629 \u05e9\u05d3\u05d4 \u519c\u7530 \u0916\u0947\u0924 \u0e17\u0e38\u0e48\u0e07 caf\u00e9"


def test_control_and_bidi_override_characters_are_shown_not_obeyed_in_index_html(tmp_path):
    """Issue 29 (Also). Was: a model's U+202E and escape sequences reached index.html raw."""
    from taravln_local.data import demo
    from taravln_local.report.html import visible
    responses = demo.demo_replay_responses(demo.ensure_demo_dataset())
    hostile = "Turn " + "".join(f"{ch}x" for ch in HIDDEN) + f" then {SCRIPTS} go"
    responses["farm_1"]["translator"] = f"<thought>t</thought>\n<after_instruction> {hostile} </after_instruction>"
    (tmp_path / "r.json").write_text(json.dumps(responses))
    run = tmp_path / "run"
    assert cli("run", "--dataset", "demo", "--bertscore", "off", "--progress", "off", "--model", "replay",
               "--model_args", f"responses={tmp_path / 'r.json'}", "--label", "lab\u202eel", "--output_path", run) == 0
    assert cli("report", "--inputs", run, "--output_path", tmp_path / "rep", "--episodes", "farm_1") == 0
    page = (tmp_path / "rep" / "index.html").read_text(encoding="utf-8")
    assert not [ch for ch in HIDDEN if ch in page]
    assert "".join(f"{mark}x" for mark in HIDDEN.values()) in page  # each one shown, in place
    assert "lab\\u202eel" in page
    assert all(word in page for word in SCRIPTS.split())  # every script stays as it is
    # a C1 control is marked too; the word diff of the timeline splits at U+0085 as at a space, so it is not above
    assert visible("a\x85b\tc\nd\u200de\u200ff") == "a\\u0085b\tc\nd\u200de\u200ff"  # whitespace, ZWJ, RLM stay
