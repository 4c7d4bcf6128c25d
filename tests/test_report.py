"""`report` on real output folders: the demo set run by the real CLI (Random, Fixed, three replay variants).

The folders are built once per module: Random and Fixed; the oracle replay with the translator on
and a ``--label``; a replay whose navigator turns the wrong way in half the episodes, with the
translator off (the ablation's baseline); and one that stops too early in a third of the episodes,
with ``--principles IR`` and one episode aborted (a decision missing from the replay file). Every
number the report writes is compared with the ``results.json`` it came from.
"""

from __future__ import annotations

import csv
import io
import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from PIL import Image, ImageStat

from helpers import read_results, read_samples
from taravln_local.data import demo
from taravln_local.eval.cli import main
from taravln_local.report.episode_pick import pick_episodes
from taravln_local.report.html import referenced_files
from taravln_local.report.inputs import read_inputs
from taravln_local.report.tables import assign_names
from taravln_local.timecode import to_seconds

GROUPS = ("low", "high", "all")
REPO = Path(__file__).resolve().parents[1]


def cli(*args: str) -> int:
    return main([str(a) for a in args])


def _responses(kind: str) -> dict:
    out = demo.demo_replay_responses(demo.ensure_demo_dataset())
    for k, (_, ep) in enumerate(sorted(out.items())):
        for t in list(ep["decide"]):
            s = to_seconds(t)
            if kind == "wrong_turn" and k % 2 == 0 and 3.0 <= s < 7.0:
                ep["decide"][t] = re.sub(r"<action>.*?</action>", "<action> [LEFT ROTATE] </action>", ep["decide"][t])
            if kind == "early_stop" and k % 3 == 0 and s >= 4.6:
                ep["decide"][t] = re.sub(r"<action>.*?</action>", "<action> [STOP] </action>", ep["decide"][t])
    if kind == "early_stop":  # one episode aborted: a decision the replay file does not have
        del out["village_2"]["decide"]["1'0"]
    return out


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    base = tmp_path_factory.mktemp("report")
    files = {}
    for kind in ("oracle", "wrong_turn", "early_stop"):
        files[kind] = base / f"{kind}.json"
        data = demo.demo_replay_responses(demo.ensure_demo_dataset()) if kind == "oracle" else _responses(kind)
        files[kind].write_text(json.dumps(data))
    common = ["--dataset", "demo", "--bertscore", "off", "--progress", "off"]
    runs = {
        "random": ["--model", "random"],
        "fixed": ["--model", "fixed"],
        "baseline": ["--model", "replay", "--model_args", f"responses={files['wrong_turn']}", "--translator", "off"],
        "ir": ["--model", "replay", "--model_args", f"responses={files['early_stop']}", "--principles", "IR"],
        "tara": ["--model", "replay", "--model_args", f"responses={files['oracle']}", "--label", "T-araVLN (oracle)"],
    }
    folders = {}
    for name, args in runs.items():
        folders[name] = base / name
        assert cli("run", "--output_path", folders[name], *common, *args) == 0
    out = base / "rep"
    assert cli("report", "--inputs", *folders.values(), "--output_path", out) == 0
    results = {n: read_results(f) for n, f in folders.items()}
    return {"base": base, "folders": folders, "out": out, "results": results}


NAMES = {"random": "Random", "fixed": "Fixed", "baseline": "AgriVLN-style", "ir": "T-araVLN[IR] (replay:early_stop)",
         "tara": "T-araVLN (oracle)"}


def _csv(path: Path) -> list[dict]:
    return list(csv.DictReader(io.StringIO(path.read_text())))


def _md_rows(path: Path) -> list[list[str]]:
    lines = [ln for ln in path.read_text().splitlines() if ln.startswith("| ")]
    return [[c.strip() for c in ln.strip("|").split(" | ")] for ln in lines]


def _md(value, spec=".3f") -> str:
    return "-" if value is None else format(value, spec)


# ------------------------------------------------------------------------------------ the numbers
def test_comparison_table_numbers_equal_each_results_json(built):
    rows = _csv(built["out"] / "table_comparison.csv")
    assert [r["method"] for r in rows] == list(NAMES.values())  # config names, and --label where given
    md = _md_rows(built["out"] / "table_comparison.md")
    header, body = md[0], md[1:]
    assert header[:4] == ["#", "Method", "LLM for T.", "Navigator"]
    for (name, res), row, md_row in zip(built["results"].items(), rows, body):
        assert row["folder"] == str(built["folders"][name])
        for g in GROUPS:
            block = res["results"][g]
            for m in ("SR", "NE", "ISR"):
                want = block[m]
                assert row[f"{g}_{m}"] == ("" if want is None else repr(want))  # exact, not rounded
                col = header.index(f"{'A2A' if g == 'all' else f'A2A ({g})'} {m}{'↓' if m == 'NE' else '↑'}")
                assert md_row[col] == _md(want)
            assert int(row[f"{g}_n"]) == block["n"] and int(row[f"{g}_aborted"]) == block["aborted"]
    assert "BERTScr." not in " ".join(header)  # --bertscore off everywhere: no BERTScore column
    assert rows[1]["llm"] == "-" and rows[3]["llm"] == "replay:early_stop"


def test_comparison_caption_states_protocol_counts_and_aborts(built):
    text = (built["out"] / "table_comparison.md").read_text()
    ir = built["results"]["ir"]["results"]
    assert ir["all"]["aborted"] == 1  # the fixture's aborted episode
    assert "protocol faithful, variant tara (evaluation from 4.0 s)" in text
    assert f"dataset demo-v{demo.DEMO_VERSION}" in text
    assert (f"aborted episodes (low / high / all): T-araVLN[IR] (replay:early_stop) "
            f"{ir['low']['aborted']} / {ir['high']['aborted']} / 1") in text
    assert f"T-araVLN[IR] (replay:early_stop) {ir['low']['n']} / {ir['high']['n']} / 11" in text  # n differs per run
    unsplit = built["results"]["ir"]["unsplit"]
    if unsplit:  # an episode aborted while deciding has no subtask count today: in neither group, and said so
        assert f"in neither low nor high (no subtask count, aborted ones included): {NAMES['ir']} {unsplit}" in text


def test_ablation_table_and_per_scene_numbers_equal_results_json(built):
    rows = _csv(built["out"] / "table_ablation.csv")
    # "+ ..." would be a formula to a spreadsheet: the CSV quotes it (issue 19 item 14; the .md shows it as is)
    assert [r["principles"] for r in rows] == ["Baseline", "'+ Inessential Removal", "T-araVLN (all five)"]
    assert [r["method"] for r in rows] == [NAMES["baseline"], NAMES["ir"], NAMES["tara"]]
    md = _md_rows(built["out"] / "table_ablation.md")[1:]
    for row, md_row, name in zip(rows, md, ("baseline", "ir", "tara")):
        block = built["results"][name]["results"]["all"]
        assert row["all_SR"] == repr(block["SR"]) and row["all_NE"] == repr(block["NE"])
        assert md_row[3:5] == [_md(block["SR"]), _md(block["NE"])] and md_row[5] == "-"  # BERTScore off
    scenes = _csv(built["out"] / "per_scene.csv")
    for row, res in zip(scenes, built["results"].values()):
        for scene in ("farm", "greenhouse", "forest", "mountain", "garden", "village"):
            assert row[f"{scene}_SR"] == repr(res["results"][scene]["SR"])
            assert row[f"{scene}_NE"] == repr(res["results"][scene]["NE"])


def test_latency_table_comes_from_each_profile(built):
    rows = _md_rows(built["out"] / "latency.md")
    header, body = rows[0], rows[1:]
    for md_row, res in zip(body, built["results"].values()):
        decide = res["profile"]["decide"]
        assert md_row[header.index("decide calls")] == str(decide["calls"])
        assert md_row[header.index("decide p50 s")] == format(decide["latency_s"]["p50"], ".3g")
        assert md_row[header.index("decisions/s")] == format(decide["calls"] / decide["batch_seconds"], ",.1f")
    assert body[0][header.index("translate p50 s")] == "-"  # Random translates nothing
    assert "0.8-2.5 s" in (built["out"] / "latency.md").read_text()


# ------------------------------------------------------------------------------------------ LaTeX
def _brace_balanced(text: str) -> bool:
    depth = 0
    for i, ch in enumerate(text):
        if ch in "{}" and i > 0 and text[i - 1] == "\\":
            continue  # \{ and \} are literal braces
        depth += {"{": 1, "}": -1}.get(ch, 0)
        if depth < 0:
            return False
    return depth == 0


@pytest.mark.parametrize("name, columns", [("table_comparison", 3 + 3 * 3), ("table_ablation", 2 + 3)])
def test_latex_fragment_has_the_layout_and_compiles(built, tmp_path, name, columns):
    tex = (built["out"] / f"{name}.tex").read_text()
    assert _brace_balanced(tex)
    spec = re.search(r"\\begin\{tabular\}\{([^}]*)\}", tex).group(1)
    assert len(re.findall(r"[lcr]", spec)) == columns
    body = tex[tex.index("\\midrule") + len("\\midrule"):tex.index("\\bottomrule")]
    data = [ln for ln in body.strip().splitlines() if ln.endswith("\\\\")]
    assert len(data) == (5 if name == "table_comparison" else 3)
    for line in data:
        assert len(re.split(r"(?<!\\)&", line)) == columns
    assert tex.index("\\toprule") < tex.index("\\midrule") < tex.index("\\bottomrule")
    assert tex.count("\\toprule") == tex.count("\\midrule") == tex.count("\\bottomrule") == 1
    if name == "table_comparison":
        assert spec == "rll ccc|ccc|ccc" and tex.count("\\cmidrule(lr)") == 3
        assert data[-1].count("\\textbf{1.00}") == 6  # the oracle: best SR and ISR in all three groups
        assert "\\underline{" in tex
    if shutil.which("pdflatex"):  # Debian's texlive-latex-base + -recommended; not in CI
        (tmp_path / f"{name}.tex").write_text(tex)
        (tmp_path / "doc.tex").write_text("\\documentclass{article}\\usepackage{booktabs}\\begin{document}"
                                          f"\\input{{{name}.tex}}\\end{{document}}\n")
        proc = subprocess.run(["pdflatex", "-interaction=nonstopmode", "-halt-on-error", "doc.tex"], cwd=tmp_path,
                              capture_output=True, text=True, timeout=120)
        assert proc.returncode == 0, proc.stdout[-2000:]


# ------------------------------------------------------------------------------------ charts, page
def _not_blank(path: Path, min_w: int, min_h: int) -> None:
    assert path.stat().st_size > 10_000, path
    with Image.open(path) as im:
        assert im.width >= min_w and im.height >= min_h, (path, im.size)
        small = im.convert("RGB").resize((im.width // 4, im.height // 4))
        assert max(ImageStat.Stat(small).stddev) > 20, path  # not one flat colour
        assert len(small.getcolors(maxcolors=1 << 16) or range(1 << 16)) > 50, path


def test_every_png_is_written_and_not_blank(built):
    out = built["out"]
    _not_blank(out / "ablation.png", 700, 350)
    _not_blank(out / "latency.png", 900, 300)
    episodes = sorted((out / "episodes").glob("*.png"))
    assert len(episodes) == 3
    for p in episodes:
        _not_blank(p, 1400, 700)


def test_default_timelines_are_the_episodes_two_language_model_runs_disagree_on(built):
    runs = read_inputs(list(built["folders"].values()))
    assign_names(runs)
    picks = pick_episodes(runs, None)
    assert {f"{eid}.png" for eid, _ in picks} == {p.name for p in (built["out"] / "episodes").glob("*.png")}
    for eid, (a, b) in picks:
        assert {a.name, b.name} <= {NAMES["baseline"], NAMES["ir"], NAMES["tara"]}  # no Random / Fixed
        assert a.by_id[eid].SR != b.by_id[eid].SR


def test_index_html_references_only_files_that_exist(built):
    out = built["out"]
    page = (out / "index.html").read_text()
    refs = referenced_files(page)
    assert refs and all((out / r).is_file() for r in refs), [r for r in refs if not (out / r).is_file()]
    assert not any("://" in r or r.startswith("/") for r in refs)  # relative links only, nothing remote
    assert "<script" not in page and "http" not in page
    for f in ("table_comparison.tex", "table_ablation.csv", "per_scene.md", "latency.md", "ablation.png",
              "latency.png"):
        assert f in refs
    assert sum(r.startswith("episodes/") and r.endswith(".png") for r in set(refs)) == 3


# ----------------------------------------------------------------------------------- refusals etc.
def _copy(built, name: str, tmp_path: Path) -> Path:
    dst = tmp_path / name
    shutil.copytree(built["folders"][name], dst)
    return dst


def test_results_json_that_disagrees_with_its_records_is_refused(built, tmp_path, capsys):
    edited = _copy(built, "fixed", tmp_path)
    res = read_results(edited)
    res["results"]["all"]["SR"] = 0.5
    (edited / "results.json").write_text(json.dumps(res))
    capsys.readouterr()
    assert cli("report", "--inputs", built["folders"]["random"], edited, "--output_path", tmp_path / "r") == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "results.all.SR: 0.5 in results.json, 0.0 from the records" in err
    lost = _copy(built, "random", tmp_path)  # a record gone from the samples file
    lines = (lost / "samples_a2a.jsonl").read_text().splitlines()
    (lost / "samples_a2a.jsonl").write_text("\n".join(lines[1:]) + "\n")
    assert cli("report", "--inputs", lost, "--output_path", tmp_path / "r2") == 2
    assert "disagrees with samples_a2a.jsonl" in capsys.readouterr().err
    assert not (tmp_path / "r").exists() and not (tmp_path / "r2").exists()


def test_unreadable_inputs_are_refused_with_one_line(built, tmp_path, capsys):
    broken = _copy(built, "random", tmp_path)
    (broken / "results.json").write_text("{")
    empty = tmp_path / "empty"
    empty.mkdir()
    for bad, words in ((broken, "results.json cannot be read"), (empty, "no results.json"),
                       (tmp_path / "nowhere", "not a folder")):
        capsys.readouterr()
        assert cli("report", "--inputs", bad, "--output_path", tmp_path / "r") == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and words in err, err
    assert cli("report", "--inputs", built["folders"]["random"], "--output_path", built["folders"]["random"]) == 2


@pytest.mark.parametrize("flag", [("--protocol", "corrected"), ("--protocol_variant", "agrivln"),
                                  ("--protocol_variant", "agrivln-2025")])
def test_inputs_under_different_protocols_are_refused(built, tmp_path, capsys, flag):
    other = tmp_path / "other"
    assert cli("run", "--dataset", "demo", "--model", "random", "--bertscore", "off", "--progress", "off",
               "--output_path", other, *flag) == 0
    capsys.readouterr()
    assert cli("report", "--inputs", built["folders"]["random"], other, "--output_path", tmp_path / "r") == 2
    err = capsys.readouterr().err.strip()
    word = "protocols" if flag[0] == "--protocol" else "protocol variants"
    assert len(err.splitlines()) == 1 and f"--inputs mix {word}" in err and flag[1] in err
    assert not (tmp_path / "r").exists()
    if flag[1] == "agrivln-2025":  # alone it is reported, its rules in the caption
        assert cli("report", "--inputs", other, "--output_path", tmp_path / "alone") == 0
        text = (tmp_path / "alone" / "table_comparison.md").read_text()
        assert "protocol faithful, variant agrivln-2025 (evaluation from 0.0 s, 2 s window all wrong, " \
               "SR under 3 m)" in text


def test_score_folder_missing_dataset_and_no_ablation(built, tmp_path, capsys):
    """A `score` output (no profile) with BERTScores, beside Random, both pointing at a dataset that is gone."""
    copy = _copy(built, "tara", tmp_path)
    lines = read_samples(copy)
    for i, rec in enumerate(lines):
        rec["bertscore_f1"] = 0.9 + i / 1000
    (copy / "samples_a2a.jsonl").write_text("".join(json.dumps(r) + "\n" for r in lines))
    scored = tmp_path / "scored"
    assert cli("score", "--dataset", "demo", "--runs", copy, "--output_path", scored) == 0
    moved = {}
    for name, folder in (("random", built["folders"]["random"]), ("scored", scored)):
        moved[name] = tmp_path / f"moved_{name}"
        shutil.copytree(folder, moved[name])
        res = json.loads((moved[name] / "results.json").read_text())
        res["config"]["dataset_path"] = str(tmp_path / "gone")
        (moved[name] / "results.json").write_text(json.dumps(res))
    out = tmp_path / "r"
    assert cli("report", "--inputs", moved["random"], moved["scored"], "--output_path", out,
               "--episodes", "farm_1") == 0
    rows = _csv(out / "table_comparison.csv")
    assert [r["method"] for r in rows] == ["Random", "T-araVLN (oracle)"]  # named by the run that was scored
    want = read_results(scored)["results"]
    assert rows[1]["all_bertscore_f1"] == repr(want["all"]["bertscore_f1"]) and rows[0]["all_bertscore_f1"] == ""
    assert "A2A BERTScr." in (out / "table_comparison.md").read_text()
    assert not (out / "table_ablation.md").exists() and not (out / "ablation.png").exists()
    page = (out / "index.html").read_text()
    assert "Skipped: Table 2" in page
    assert f"dataset not found at {tmp_path / 'gone'}" in page
    assert "no profile (folders written by `score`" in (out / "latency.md").read_text()
    _not_blank(out / "episodes" / "farm_1.png", 1400, 500)
    assert all((out / r).is_file() for r in referenced_files(page))


def test_report_command_never_imports_torch(built, tmp_path):
    code = ("import sys; from taravln_local.eval.cli import main; "
            f"rc = main(['report', '--inputs', {str(built['folders']['fixed'])!r}, '--output_path', "
            f"{str(tmp_path / 'r')!r}, '--episodes', 'farm_1']); "
            "heavy = [m for m in ('torch', 'transformers', 'bert_score') if m in sys.modules]; "
            "print(heavy); sys.exit(rc or (1 if heavy else 0))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert (tmp_path / "r" / "index.html").is_file()


def test_method_names_come_from_the_config_and_are_told_apart():
    from taravln_local.outputs.results import ResultsConfig
    from taravln_local.report import names

    def c(**keys):  # a results.json config block with only these keys
        return ResultsConfig.from_json(keys)

    hf = {"model": "hf", "model_args": "llm=qwen2.5-7b-instruct,vlm=qwen2.5-vl-7b-instruct"}
    assert names.method_name(c(**hf)) == "T-araVLN (Qwen2.5-7B-Instruct)"  # the model card's hub name
    assert names.method_name(c(**hf, translator="off")) == "AgriVLN-style"
    assert names.method_name(c(model="fixed", translator="on")) == "Fixed"
    assert names.method_name(c(**hf, label="  mine ")) == "mine"
    split = c(model="openai", model_args="vlm=Qwen/Qwen2.5-VL-7B-Instruct", llm_model="hf",
              llm_model_args="llm=/models/my-llm.gguf", principles="RM,IR")
    assert names.method_name(split) == "T-araVLN[IR,RM] (my-llm)"  # --llm_model serves the translator
    assert names.principle_set_name(split) == "+ IR + RM"
    assert names.principle_set_name(c(**hf, principles="ER")) == "+ Errors Revision"
    assert names.principle_set_name(c(**hf, translator="off")) == "Baseline"
    two_navs = [c(**hf, translator="off"), c(model="hf", translator="off", model_args="vlm=qwen3-vl-8b-instruct")]
    assert names.unique_names(two_navs, ["a", "b"]) == ["AgriVLN-style / nav Qwen2.5-VL-7B-Instruct",
                                                        "AgriVLN-style / nav Qwen3-VL-8B-Instruct"]
    assert names.unique_names([c(**hf), c(**hf)], ["x", "x"]) == ["T-araVLN (Qwen2.5-7B-Instruct) #1",
                                                                "T-araVLN (Qwen2.5-7B-Instruct) #2"]
    # a key the file lacks: run's own default (all five principles, the translator on), not a re-typed one
    assert names.principle_list(c(model="hf")) == ["IR", "ER", "HL", "RR", "RM"]
    assert names.translates(c(model="hf")) and not names.translates(c(model="random"))


def test_inputs_on_different_datasets_are_refused(built, tmp_path, capsys):
    other = _copy(built, "fixed", tmp_path)
    res = read_results(other)
    res["config"]["dataset_path"] = "/data/A2A"
    (other / "results.json").write_text(json.dumps(res))
    capsys.readouterr()
    assert cli("report", "--inputs", built["folders"]["random"], other, "--output_path", tmp_path / "r") == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--inputs mix datasets" in err and "/data/A2A" in err
