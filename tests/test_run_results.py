"""``RunResults``: the typed results.json gives back exactly the file it read, and every way a file cannot
be used is one line naming the folder (and, for a wrong shape, the key).

Real files: a replay run and a Random run of the demo set through the CLI, and a ``score`` of the
replay run (a config with a ``source`` block, no profile).
"""

from __future__ import annotations

import ast
import json
from dataclasses import dataclass
from pathlib import Path

import pytest

from taravln_local.config.run_config import RunConfig
from taravln_local.data import demo
from taravln_local.eval.cli import main
from taravln_local.outputs.json_block import JsonBlock, ShapeError
from taravln_local.outputs.results import (GroupMetrics, ResultsConfig, ResultsFileError, RunResults, Spread,
                                           write_results)
from taravln_local.outputs.table import format_table
from taravln_local.text_safety import dumps

PACKAGE = Path(__file__).resolve().parents[1] / "taravln_local"
COMMON = ["--dataset", "demo", "--bertscore", "off", "--progress", "off"]


@pytest.fixture(scope="module")
def folders(tmp_path_factory):
    base = tmp_path_factory.mktemp("results")
    responses = base / "oracle.json"
    responses.write_text(json.dumps(demo.demo_replay_responses(demo.ensure_demo_dataset())))
    out = {"replay": base / "replay", "random": base / "random", "scored": base / "scored"}
    assert main(["run", "--output_path", str(out["replay"]), *COMMON, "--model", "replay",
                 "--model_args", f"responses={responses}"]) == 0
    assert main(["run", "--output_path", str(out["random"]), *COMMON, "--model", "random", "--limit", "3"]) == 0
    assert main(["score", "--dataset", "demo", "--runs", str(out["replay"]), "--output_path", str(out["scored"]),
                 "--protocol", "corrected"]) == 0
    return out


def _copy(src: Path, dst: Path, edit=None) -> Path:
    dst.mkdir()
    data = json.loads((src / "results.json").read_text())
    if edit is not None:
        edit(data)
    (dst / "results.json").write_text(json.dumps(data))
    return dst


# ------------------------------------------------------------------------------------- round trip
@pytest.mark.parametrize("name", ["replay", "random", "scored"])
def test_a_real_results_json_reads_back_to_the_same_dict_and_bytes(folders, name):
    path = folders[name] / "results.json"
    data = json.loads(path.read_text())
    results = RunResults.read(folders[name])
    again = results.to_json()
    assert again == data
    assert json.dumps(again) == json.dumps(data)  # the same key order at every level
    assert dumps(again, indent=2, default=str) == path.read_text()  # what write_results writes: the same bytes
    if results.profile is not None:
        assert results.profile.to_json() == json.loads((folders[name] / "profile.json").read_text())


def test_write_results_writes_the_files_it_read(folders, tmp_path):
    for name in ("replay", "scored"):
        out = tmp_path / name
        write_results(out, RunResults.read(folders[name]))
        assert (out / "results.json").read_bytes() == (folders[name] / "results.json").read_bytes()
        assert (out / "profile.json").exists() == (folders[name] / "profile.json").exists()
        if (out / "profile.json").exists():
            assert (out / "profile.json").read_bytes() == (folders[name] / "profile.json").read_bytes()


def test_fields_are_read_by_name(folders):
    data = json.loads((folders["random"] / "results.json").read_text())
    results = RunResults.read(folders["random"])
    assert results.group("all").SR == data["results"]["all"]["SR"] and results.group("all").n == 3
    assert results.group("nowhere") is None
    assert results.scene_names() == [k for k in data["results"] if k not in ("all", "low", "high")]
    assert results.n_samples.limit == 3 and results.n_samples.effective == data["n-samples"]["effective"]
    assert results.config.hash == data["config"]["hash"] and results.config.command == "run"
    assert results.config.model == "random" and results.config.limit == 3
    assert results.calls.n_decision_calls == data["calls"]["n_decision_calls"]
    assert results.profile.decide.calls == data["profile"]["decide"]["calls"]
    assert results.profile.stage("decide") is results.profile.decide
    assert results.profile.decide.n_decision_calls_upstream_range == data["calls"]["n_decision_calls_upstream_range"]
    scored = RunResults.read(folders["scored"])
    assert scored.config.command == "score" and scored.profile is None
    assert scored.config.source.layout == "samples"
    assert scored.config.source.run_config.model == "replay"
    assert scored.runs_path == str(folders["replay"].resolve())


def test_unknown_keys_are_kept_in_place(folders):
    data = json.loads((folders["random"] / "results.json").read_text())
    data = {"from_a_newer_version": [1, 2], **data}
    data["config"]["new_flag"] = "x"
    data["results"]["all"]["SR_ci"] = [0.1, 0.2]
    results = RunResults.from_json(data)
    assert results.to_json() == data and list(results.to_json()) == list(data)
    assert list(results.to_json()["config"]) == list(data["config"])
    assert results.unknown == {"from_a_newer_version": [1, 2]}


def test_a_key_the_file_lacks_is_none_or_runs_own_default():
    config = ResultsConfig.from_json({"model": "hf"})
    assert config.protocol is None and config.hash is None and config.limit is None
    defaults = RunConfig.__dataclass_fields__
    assert config.translator is True and defaults["translator"].default is None  # unset until the method says
    assert config.principles == defaults["principles"].default
    assert config.complexity == defaults["complexity"].default
    assert config.has("model") and not config.has("complexity")
    assert config.to_json() == {"model": "hf"}  # what was not there is not written either


def test_a_block_made_in_code_writes_every_field_and_a_field_set_later_is_added():
    assert list(Spread(p50=1.0).to_json()) == ["p50", "p95", "mean", "total"]
    group = GroupMetrics.from_json({"SR": 0.5, "n": 2})
    group.aborted = 1
    assert group.to_json() == {"SR": 0.5, "n": 2, "aborted": 1}


def test_the_table_reads_run_results(folders, capsys):
    table = format_table(RunResults.read(folders["random"]))
    assert table.splitlines()[0].endswith("| LIMITED to 3 episodes")
    assert "decide " in table  # the profile's stage line


# ---------------------------------------------------------------------------------- one-line errors
def test_a_missing_file_is_one_line_that_says_so(tmp_path):
    with pytest.raises(ResultsFileError) as err:
        RunResults.read(tmp_path)
    assert err.value.missing
    assert str(err.value) == (f"{tmp_path}: no results.json (a run that has not finished, or not an "
                              "output folder)")


@pytest.mark.parametrize("text, words", [("{", "results.json cannot be read (Expecting property name"),
                                         (b"\xff\xfe{", "results.json cannot be read ("),
                                         ("[1, 2]", "results.json has no 'results' and 'config' blocks"),
                                         ('{"results": {}}', "results.json has no 'results' and 'config' blocks")])
def test_an_unreadable_or_foreign_file_is_one_line(tmp_path, text, words):
    path = tmp_path / "results.json"
    path.write_bytes(text if isinstance(text, bytes) else text.encode())
    with pytest.raises(ResultsFileError) as err:
        RunResults.read(tmp_path)
    assert not err.value.missing
    assert str(err.value).startswith(f"{tmp_path}: {words}") and "\n" not in str(err.value)


@pytest.mark.parametrize("edit, words", [
    (lambda d: d["n-samples"].update(effective="12"), "n-samples.effective must be an integer or null; got '12' (str)"),
    (lambda d: d["results"]["all"].update(SR=True), "results.all.SR must be a number or null; got True (bool)"),
    (lambda d: d["config"].update(hash=5), "config.hash must be a string or null; got 5 (int)"),
    (lambda d: d["profile"]["decide"].update(calls=None), "profile.decide.calls must be an integer; got null"),
    (lambda d: d["aborted"].append("farm_1"), "aborted[0] must be an object; got 'farm_1' (str)"),
    (lambda d: d["results"].update(farm=[]), "results.farm must be an object; got [] (list)"),
])
def test_a_value_of_the_wrong_type_is_one_line_naming_the_key(folders, tmp_path, edit, words):
    bad = _copy(folders["random"], tmp_path / "bad", edit)
    with pytest.raises(ResultsFileError) as err:
        RunResults.read(bad)
    assert str(err.value) == f"{bad}: results.json: {words}"


def test_from_json_raises_a_shape_error_naming_the_field():
    with pytest.raises(ShapeError) as err:
        ResultsConfig.from_json({"source": {"run_config": {"limit": "5"}}}, "config")
    assert err.value.path == "config.source.run_config.limit"
    assert str(err.value) == "config.source.run_config.limit must be an integer or null; got '5' (str)"


def test_a_required_key_that_is_missing_is_named():
    @dataclass
    class Pair(JsonBlock):
        left: int
        right: int = 0

    assert Pair.from_json({"left": 1}).to_json() == {"left": 1}
    with pytest.raises(ShapeError, match=r"^pair\.left is missing$"):
        Pair.from_json({"right": 1}, "pair")


# ------------------------------------------------------------------------- the readers go through it
READERS = ["outputs/table.py", "report/tables.py", "report/build.py", "report/inputs.py", "report/names.py",
           "report/charts.py", "commands/sweep_command.py", "commands/score_command.py"]


@pytest.mark.parametrize("module", READERS)
def test_results_readers_use_no_dict_lookups(module):
    text = (PACKAGE / module).read_text()
    assert text.count('.get("') == 0, module
    assert '"results.json"' not in text  # the file name lives in outputs/layout.py


def test_report_imports_nothing_from_backends():
    for path in (PACKAGE / "report").glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import) else
                     [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            assert not any(n.startswith("taravln_local.backends") for n in names), (path.name, names)


def test_score_refuses_a_run_config_of_the_wrong_shape_in_one_line(folders, tmp_path, capsys):
    import shutil

    runs = tmp_path / "runs"
    shutil.copytree(folders["replay"], runs)
    lock = json.loads((runs / "run_config.json").read_text())
    lock["config"]["limit"] = "all"
    (runs / "run_config.json").write_text(json.dumps(lock))
    capsys.readouterr()
    assert main(["score", "--dataset", "demo", "--runs", str(runs), "--output_path", str(tmp_path / "s")]) == 2
    err = capsys.readouterr().err.strip()
    assert err == (f"error: --runs {runs}: run_config.json: config.limit must be an integer or null; "
                   "got 'all' (str)")


def test_score_of_a_folder_without_results_json_still_scores_its_records(folders, tmp_path):
    import shutil

    runs = tmp_path / "runs"
    shutil.copytree(folders["replay"], runs)
    (runs / "results.json").unlink()
    assert main(["score", "--dataset", "demo", "--runs", str(runs), "--output_path", str(tmp_path / "s")]) == 0
    scored = RunResults.read(tmp_path / "s")
    assert scored.config.hash == RunResults.read(folders["replay"]).config.hash  # the run's own settings
    assert scored.groups_json() == RunResults.read(folders["replay"]).groups_json()
