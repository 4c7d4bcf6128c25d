"""Comparing runs (issue 20, items 4 and 5): intervals in results.json, the table and ``report``; the paired table.

Real folders: replay runs of the demo set through the CLI whose per-episode outcomes are known by
construction -- the oracle solves every episode; ``turn`` turns the wrong way in the even-numbered
episodes (in sorted order) and fails them; ``early`` stops too early in every third and fails those;
``mixed`` does both kinds of mistake (other episodes) and matches numbers written by the code before
intervals existed. Expected discordant counts and McNemar p-values are worked out here from those
sets, with an exact binomial written in this file.
"""

from __future__ import annotations

import csv
import io
import json
import math
import re
from fractions import Fraction
from pathlib import Path

import pytest

from taravln_local.data import demo
from taravln_local.eval.cli import main
from taravln_local.outputs.layout import SAMPLES_NAME
from taravln_local.outputs.samples import SamplesFile
from taravln_local.protocol.intervals import intervals_by_group
from taravln_local.protocol.paired import compare_runs
from taravln_local.timecode import to_seconds

COMMON = ["--dataset", "demo", "--bertscore", "off", "--progress", "off"]
IDS = sorted(demo.demo_replay_responses(demo.ensure_demo_dataset()))
FAILS = {"oracle": set(), "turn": {i for i in range(12) if i % 2 == 0}, "early": {i for i in range(12) if i % 3 == 0},
         "mixed": {i for i in range(12) if i % 3 == 0 or i % 4 == 1}}
LABELS = {"oracle": "oracle", "turn": "wrong turns", "early": "early stops", "mixed": "mixed"}

# results.json's "results" of the mixed replay and of Random, as written before intervals existed: (SR, NE, ISR, n)
BEFORE = {
    "mixed": {"all": (0.5, 2.9739999999999998, 0.5625, 12), "farm": (0.0, 5.4715, 0.2, 2),
              "greenhouse": (0.5, 1.0525, 0.8, 2), "forest": (0.5, 3.1135, 0.5, 2), "mountain": (0.5, 3.77, 0.4, 2),
              "garden": (0.5, 4.4365, 0.5, 2), "village": (1.0, 0.0, 1.0, 2),
              "low": (0.6666666666666666, 1.0046666666666668, 0.8333333333333334, 6),
              "high": (0.3333333333333333, 4.9433333333333325, 0.4, 6)},
    "random": {"all": (0.0, 7.606083333333333, None, 12), "farm": (0.0, 6.390000000000001, None, 2),
               "greenhouse": (0.0, 6.209, None, 2), "forest": (0.0, 7.92, None, 2), "mountain": (0.0, 7.92, None, 2),
               "garden": (0.0, 7.839, None, 2), "village": (0.0, 9.3585, None, 2), "low": (0.0, 6.04, None, 6),
               "high": (0.0, 9.172166666666667, None, 6)},
}


def cli(*args: object) -> int:
    return main([str(a) for a in args])


def report(*args: object) -> int:
    """``report`` drawing one episode timeline (the tables are what these tests read)."""
    return cli("report", *args, "--episodes", IDS[0])


def _responses(kind: str) -> dict:
    out = demo.demo_replay_responses(demo.ensure_demo_dataset())
    for k, eid in enumerate(IDS):
        decide = out[eid]["decide"]
        for t in list(decide):
            s = to_seconds(t)
            turn = (kind == "turn" and k % 2 == 0) or (kind == "mixed" and k % 4 == 1)
            early = kind in ("early", "mixed") and k % 3 == 0
            if early and s >= 4.6:  # first, as BEFORE's run did: a turn overwrites it (episode 9 of mixed)
                decide[t] = re.sub(r"<action>.*?</action>", "<action> [STOP] </action>", decide[t])
            if turn and 3.0 <= s < 7.0:
                decide[t] = re.sub(r"<action>.*?</action>", "<action> [LEFT ROTATE] </action>", decide[t])
    return out


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    base = tmp_path_factory.mktemp("comparing")
    folders = {}
    for kind in FAILS:
        responses = base / f"{kind}.json"
        responses.write_text(json.dumps(_responses(kind)))
        folders[kind] = base / kind
        assert cli("run", "--output_path", folders[kind], *COMMON, "--model", "replay", "--model_args",
                   f"responses={responses}", "--label", LABELS[kind]) == 0
    folders["random"] = base / "random"
    assert cli("run", "--output_path", folders["random"], *COMMON, "--model", "random") == 0
    folders["subset"] = base / "subset"
    assert cli("run", "--output_path", folders["subset"], *COMMON, "--model", "random", "--label", "subset",
               "--episodes", ",".join(IDS[:4])) == 0
    return folders


def records(folder: Path) -> list:
    res = json.loads((folder / "results.json").read_text())
    return list(SamplesFile(folder / SAMPLES_NAME).latest_by_episode(res["config"]["hash"]).values())


def results(folder: Path) -> dict:
    return json.loads((folder / "results.json").read_text())


def _csv(path: Path) -> list[dict]:
    return list(csv.DictReader(io.StringIO(path.read_text())))


def mcnemar(b: int, c: int) -> Fraction:
    """Exact two-sided McNemar: twice the smaller binomial(b + c, 1/2) tail, at most 1 (written independently)."""
    n, k = b + c, min(b, c)
    if n == 0:
        return Fraction(1)
    tail = Fraction(sum(math.factorial(n) // (math.factorial(i) * math.factorial(n - i)) for i in range(k + 1)), 2 ** n)
    return min(Fraction(1), 2 * tail)


# ------------------------------------------------------------------------------------- results.json
def test_the_outcomes_are_the_ones_built(runs):
    for kind, fails in FAILS.items():
        by_id = {r.episode_id: r.SR for r in records(runs[kind])}
        assert {i for i, eid in enumerate(IDS) if by_id[eid] == 0} == fails, kind


@pytest.mark.parametrize("kind", ["mixed", "random", "early"])
def test_results_json_intervals_equal_intervals_by_group(runs, kind):
    res = results(runs[kind])
    want = intervals_by_group(records(runs[kind]), res["config"]["complexity"], seed=0, resamples=2000)
    assert res["intervals"] == {name: g.to_json() for name, g in want.items()}
    assert list(res["intervals"]) == list(res["results"])  # the same groups, in the same order
    assert res["interval_method"] == {"SR": "wilson", "others": "bootstrap-percentile", "level": 0.95, "seed": 0,
                                      "resamples": 2000}
    for name, block in res["results"].items():  # every point is the results float itself
        for metric in ("SR", "NE", "ISR"):
            span = res["intervals"][name][metric]
            assert (span["point"] if span else None) == block[metric]
            assert span is None or span["low"] <= span["point"] <= span["high"]


@pytest.mark.parametrize("kind", ["mixed", "random"])
def test_faithful_point_values_are_those_written_before_intervals(runs, kind, tmp_path):
    for folder in (runs[kind], tmp_path / "scored"):
        if folder != runs[kind]:  # score recomputes the same file: the same points, the same intervals
            assert cli("score", "--dataset", "demo", "--runs", runs[kind], "--output_path", folder) == 0
        res = results(folder)
        got = {g: (b["SR"], b["NE"], b["ISR"], b["n"]) for g, b in res["results"].items()}
        assert got == BEFORE[kind]
        assert all(type(a) is type(b) for g in got for a, b in zip(got[g], BEFORE[kind][g]))  # bit for bit
    assert results(tmp_path / "scored")["intervals"] == results(runs[kind])["intervals"]


def test_the_printed_table_shows_each_interval(runs, tmp_path, capsys):
    capsys.readouterr()
    assert cli("score", "--dataset", "demo", "--runs", runs["mixed"], "--output_path", tmp_path / "s") == 0
    table = capsys.readouterr().out
    res = results(runs["mixed"])
    for name in ("all", "farm", "low"):
        cells = [f"{res['results'][name][m]:.3f} [{res['intervals'][name][m]['low']:.3f}, "
                 f"{res['intervals'][name][m]['high']:.3f}]" for m in ("SR", "NE", "ISR")]
        line = next(ln for ln in table.splitlines() if ln.startswith(f"{name} "))
        assert all(c in line for c in cells), line
    assert "95% intervals in brackets: SR wilson; NE, ISR, BERTScore bootstrap-percentile over episodes " \
           "(2000 resamples, seed 0)" in table


# ------------------------------------------------------------------------------------------ report
def test_report_tables_carry_the_intervals_of_results_json(runs, tmp_path):
    assert report("--inputs", runs["oracle"], runs["mixed"], "--output_path", tmp_path / "r") == 0
    row = _csv(tmp_path / "r" / "table_comparison.csv")[1]
    spans = results(runs["mixed"])["intervals"]
    for group in ("low", "high", "all"):
        for m in ("SR", "NE", "ISR"):
            assert row[f"{group}_{m}_low"] == repr(spans[group][m]["low"])
            assert row[f"{group}_{m}_high"] == repr(spans[group][m]["high"])
    md = (tmp_path / "r" / "table_comparison.md").read_text()
    assert f"| [{spans['all']['SR']['low']:.3f}, {spans['all']['SR']['high']:.3f}] |" in md
    assert "A2A SR 95% CI" in md and "95% intervals (in the Markdown, HTML and CSV forms): SR wilson" in md
    assert "95% CI" not in (tmp_path / "r" / "table_comparison.tex").read_text()  # the paper's layout


def test_the_html_table_shows_each_interval_in_its_point_cell(runs, tmp_path):
    """Table 1 on the page: ``0.630 [0.606, 0.654]`` in one cell (no "95% CI" columns), so 3 groups x 3 metrics
    are 9 number columns; the Markdown keeps its interval columns and the CSV its bounds."""
    assert report("--inputs", runs["oracle"], runs["mixed"], "--output_path", tmp_path / "r") == 0
    page = (tmp_path / "r" / "index.html").read_text()
    table1 = page[page.index('id="comparison"'):]
    table1 = table1[:table1.index("</table>")]
    heads = re.findall(r"<th[^>]*>([^<]*)</th>", table1.split("</tr>", 2)[1])
    assert [h for h in heads if h.endswith(("↑", "↓"))] == ["SR↑", "NE↓", "ISR↑"] * 3
    assert "95% CI" not in table1
    res = results(runs["mixed"])
    spans = res["intervals"]["all"]
    want = (f"{res['results']['all']['SR']:.3f} <span class=\"ci\">[{spans['SR']['low']:.3f}, "
            f"{spans['SR']['high']:.3f}]</span>")
    assert want in table1
    assert "A2A SR 95% CI" in (tmp_path / "r" / "table_comparison.md").read_text()


def test_report_refuses_intervals_that_disagree_with_the_records(runs, tmp_path, capsys):
    for edit, words in ((lambda d: d["intervals"]["all"]["NE"].update(low=0.0), "intervals.all.NE.low"),
                        (lambda d: d["interval_method"].update(resamples=10 ** 9), "interval_method.resamples")):
        copy = tmp_path / words
        copy.mkdir()
        (copy / SAMPLES_NAME).write_bytes((runs["mixed"] / SAMPLES_NAME).read_bytes())
        data = results(runs["mixed"])
        edit(data)
        (copy / "results.json").write_text(json.dumps(data))
        capsys.readouterr()
        assert report("--inputs", copy, "--output_path", tmp_path / "r") == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and words in err, err


def test_a_folder_written_before_intervals_still_gets_them(runs, tmp_path):
    old = tmp_path / "old"
    old.mkdir()
    (old / SAMPLES_NAME).write_bytes((runs["mixed"] / SAMPLES_NAME).read_bytes())
    data = results(runs["mixed"])
    del data["intervals"], data["interval_method"]
    (old / "results.json").write_text(json.dumps(data))
    assert report("--inputs", old, "--output_path", tmp_path / "r") == 0
    row = _csv(tmp_path / "r" / "table_comparison.csv")[0]
    assert row["all_NE_low"] == repr(results(runs["mixed"])["intervals"]["all"]["NE"]["low"])


def _paired_rows(folder: Path) -> dict[str, dict]:
    return {r["method"]: r for r in _csv(folder / "table_paired.csv")}


def _expect(row: dict, baseline: str, run: str) -> None:
    """Discordant counts and McNemar p worked out from the built outcome sets."""
    only_baseline = len(FAILS[run] - FAILS[baseline])  # the run failed, the baseline solved
    only_run = len(FAILS[baseline] - FAILS[run])
    assert (int(row["only_baseline"]), int(row["only_run"])) == (only_baseline, only_run), (baseline, run)
    assert float(row["mcnemar_p"]) == float(mcnemar(only_baseline, only_run))
    assert float(row["SR_delta"]) == (12 - len(FAILS[run])) / 12 - (12 - len(FAILS[baseline])) / 12  # B - A means
    assert int(row["n"]) == 12 and int(row["excluded"]) == 0


def test_paired_table_counts_discordant_episodes_and_mcnemar(runs, tmp_path):
    out = tmp_path / "r"
    assert report("--inputs", runs["turn"], runs["oracle"], runs["early"], "--output_path", out) == 0
    rows = _paired_rows(out)  # the baseline is the first input
    assert list(rows) == [LABELS["oracle"], LABELS["early"]]
    _expect(rows[LABELS["oracle"]], "turn", "oracle")   # 0 / 6: p = 2 / 64
    _expect(rows[LABELS["early"]], "turn", "early")     # 2 / 4: p = 2 * 22 / 64
    assert rows[LABELS["oracle"]]["mcnemar_p"] == repr(0.03125)
    assert rows[LABELS["early"]]["mcnemar_p"] == repr(0.6875)
    # the intervals are compare_runs' on the same records, and the marker sits where one includes 0
    want = compare_runs(records(runs["turn"]), records(runs["early"]))
    row = rows[LABELS["early"]]
    for m in ("SR", "NE", "ISR"):
        d = getattr(want, m)
        assert (row[f"{m}_delta_low"], row[f"{m}_delta_high"]) == (repr(d.low), repr(d.high))
        assert row[f"{m}_delta_includes_zero"] == str(d.includes_zero)
    md = (out / "table_paired.md").read_text()
    assert f"[{want.SR.low:.3f}, {want.SR.high:.3f}] †" in md and "against the baseline" in md
    assert (out / "table_paired.tex").is_file() and "table_paired.md" in (out / "index.html").read_text()


def test_baseline_flag_picks_the_row_and_an_unknown_one_is_refused(runs, tmp_path, capsys):
    out = tmp_path / "r"
    assert report("--inputs", runs["turn"], runs["oracle"], runs["early"], "--output_path", out,
               "--baseline", LABELS["oracle"]) == 0
    rows = _paired_rows(out)
    assert list(rows) == [LABELS["turn"], LABELS["early"]]
    _expect(rows[LABELS["turn"]], "oracle", "turn")     # 6 / 0
    _expect(rows[LABELS["early"]], "oracle", "early")   # 4 / 0: p = 2 / 16
    assert report("--inputs", runs["turn"], runs["oracle"], "--output_path", tmp_path / "f",
               "--baseline", str(runs["oracle"])) == 0  # a folder names it too
    assert list(_paired_rows(tmp_path / "f")) == [LABELS["turn"]]
    capsys.readouterr()
    assert report("--inputs", runs["turn"], runs["oracle"], "--output_path", tmp_path / "x",
               "--baseline", "nobody") == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--baseline 'nobody'" in err and not (tmp_path / "x").exists()


def test_runs_over_different_episodes_are_refused_for_the_paired_table_only(runs, tmp_path, capsys):
    out = tmp_path / "r"
    capsys.readouterr()
    assert report("--inputs", runs["oracle"], runs["subset"], "--output_path", out) == 0
    err = capsys.readouterr().err
    refused = [ln for ln in err.splitlines() if "paired comparison refused" in ln]
    assert len(refused) == 1 and "subset" in refused[0] and "8 episode ids differ" in refused[0]
    assert not list(out.glob("table_paired.*"))  # nothing could be paired: no table
    page = (out / "index.html").read_text()
    assert "paired comparison refused: 8 episode ids differ" in page
    assert (out / "table_comparison.md").is_file() and (out / "per_scene.csv").is_file()  # the rest is written
    # beside a run that can be paired, the other is left out with its one line in the table's notes
    assert report("--inputs", runs["oracle"], runs["subset"], runs["early"], "--output_path", tmp_path / "m") == 0
    assert list(_paired_rows(tmp_path / "m")) == [LABELS["early"]]
    assert "subset (B) against the baseline oracle (A): paired comparison refused" in \
        (tmp_path / "m" / "table_paired.md").read_text()


@pytest.mark.parametrize("low, high", [(1.07, 50.4), (0.0167, 7.5), (3e-7, 9.0), (1.0, 2.6e6)])
def test_log_axes_label_few_ticks_as_plain_text(low, high):
    """A log axis spanning under two decades labelled every minor tick (``2x10^0``, ``3x10^0``, ...): the throughput
    chart's labels ran into each other. Now: no minor labels, at most nine major ones, plain text."""
    from taravln_local.report.charts import count_text, new_figure, readable_log_axis, seconds_text

    fig = new_figure(4.0, 2.0)
    ax = fig.subplots()
    ax.barh([0], [high / 2])
    ax.set_xscale("log")
    ax.set_xlim(low, high)
    readable_log_axis(ax.xaxis, seconds_text)
    fig.canvas.draw()
    shown = [t.get_text() for t in ax.xaxis.get_ticklabels() if t.get_text()
             and low <= t.get_position()[0] <= high]
    assert 2 <= len(shown) <= 9, shown
    assert all(t.get_text() == "" for t in ax.xaxis.get_ticklabels(minor=True))
    assert all("$" not in t and "^" not in t for t in shown), shown
    assert [seconds_text(v) for v in (0.2, 3e-6, 1.0, 2.5)] == ["200 ms", "3 µs", "1 s", "2.5 s"]
    assert [count_text(v) for v in (2.0, 50.0, 3000.0, 1.2e6)] == ["2", "50", "3k", "1.2M"]
