"""Output folders fed hostile but possible contents (issue 19, items 2, 6, 7, 9, 13, 16 and the guided budget).

A folder a run, ``score``, ``report`` or ``sweep`` reads may have been copied, hand-edited, planted or be
in use: a torn last line while a run appends, a part file that is a link to a file elsewhere, a FIFO or a
link to ``/dev/zero`` as ``results.json``, 100,000 nested brackets, a 300-character name. Each test here
failed before its fix (the probe and the old outcome are in each docstring) and holds the one-line rule.
"""

from __future__ import annotations

import json
import logging
import os
from pathlib import Path

import pytest

from helpers import copy_of
from taravln_local.backends.registry import served_at_args
from taravln_local.config.run_config import RunConfig
from taravln_local.eval.cli import main
from taravln_local.guided_budget import grammar_tokens, over_budget
from taravln_local.outputs.part_files import fold_part_files
from taravln_local.outputs.results import RunResults, ResultsFileError
from taravln_local.outputs.samples import SamplesFile
from taravln_local.runner.backend_pair import BackendRequest
from taravln_local.sweep.experiment import MAX_SLUG, slug
from taravln_local.sweep.models import ModelPool, pool_key

COMMON = ["--dataset", "demo", "--model", "random", "--bertscore", "off", "--progress", "off"]


def cli(*args: object) -> int:
    return main([str(a) for a in args])


@pytest.fixture(scope="module")
def finished(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("hostile_folders") / "base"
    assert cli("run", "--output_path", out, *COMMON) == 0
    return out


def one_error(capsys) -> str:
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    errors = [line for line in err if line.startswith("error: ")]
    assert len(errors) == 1 and not any("Traceback" in line for line in err), err
    return errors[0]


# ------------------------------------------------------------------------------- item 2: where a model is served
def _request(url: str) -> BackendRequest:
    return BackendRequest("openai", {"model": "qwen", "base_url": url, "concurrency": "4"}, frozenset({"decide"}))


def test_rows_on_two_servers_are_two_backends_with_one_config_hash():
    """Was: both rows keyed ('openai', model=qwen): row B was served by A's server and shared its answers."""
    assert served_at_args("openai") == ("base_url",)
    a, b = _request("http://127.0.0.1:8001/v1"), _request("http://127.0.0.1:8002/v1")
    assert pool_key(a) != pool_key(b)
    assert pool_key(a) == pool_key(BackendRequest("openai", {**a.args, "concurrency": "16"}, a.stages))
    configs = [RunConfig(dataset="demo", model="openai", model_args=f"model=qwen,base_url={r.args['base_url']}",
                         output_path=f"/tmp/x{i}") for i, r in enumerate((a, b))]
    assert len(ModelPool(configs)._stages) == 2
    from taravln_local.config.identity import config_hash  # the hash still leaves the address out
    assert config_hash(configs[0].to_dict(), {}) == config_hash(configs[1].to_dict(), {})


# ------------------------------------------------------------------------------- item 6: readers never write
def test_score_and_report_skip_a_torn_last_line_and_leave_the_folder_as_it_was(finished, tmp_path, capsys):
    """Was: opening the samples file cut the torn line, so `score` and `report` changed what they read."""
    run = copy_of(finished, tmp_path)
    samples = run / "samples_a2a.jsonl"
    with open(samples, "ab") as f:
        f.write(b'{"episode_id": "farm_1", "status"')  # a run appending right now, or a crash mid-write
    before = samples.read_bytes()
    assert cli("report", "--inputs", run, "--output_path", tmp_path / "rep") == 0
    assert cli("score", "--runs", run, "--dataset", "demo", "--bertscore", "off",
               "--output_path", tmp_path / "scored") == 0
    assert samples.read_bytes() == before
    assert sorted(p.name for p in run.iterdir()) == ["first_requests.json", "profile.json", "results.json",
                                                     "run_config.json", "samples_a2a.jsonl"]
    reader = SamplesFile(samples)
    assert len(list(reader.records())) == 12 and samples.read_bytes() == before
    with pytest.raises(RuntimeError):
        reader.append(next(reader.records()))  # a reader cannot write


def test_only_the_lock_holder_cuts_the_torn_line_reading_back_from_the_end(finished, tmp_path, monkeypatch):
    run = copy_of(finished, tmp_path)
    samples = run / "samples_a2a.jsonl"
    whole = samples.read_bytes()
    samples.write_bytes(whole + b'{"torn')
    monkeypatch.setattr(Path, "read_bytes", lambda self: pytest.fail("a whole-file read to find the last byte"))
    SamplesFile.for_writing(samples)
    monkeypatch.undo()
    assert samples.read_bytes() == whole


# ------------------------------------------------------------------------------- item 7: links in the folder
@pytest.mark.parametrize("name", ["samples.rank0.jsonl", "samples_a2a.jsonl", "results.json", "run_config.json",
                                  ".taravln.lock"])
def test_a_link_in_the_output_folder_is_refused_and_its_target_untouched(finished, tmp_path, capsys, name):
    """Was: a linked part file's target was truncated and the link unlinked; a linked samples file's target
    got records appended."""
    run = copy_of(finished, tmp_path)
    target = tmp_path / "elsewhere.txt"
    target.write_bytes(b"precious\nno newline at the end")
    if (run / name).exists():
        (run / name).unlink()
    (run / name).symlink_to(target)
    assert cli("run", "--output_path", run, *COMMON) == 2
    assert "is a symbolic link" in one_error(capsys)
    assert target.read_bytes() == b"precious\nno newline at the end" and (run / name).is_symlink()


def test_a_planted_tmp_link_is_replaced_not_followed(tmp_path):
    from taravln_local.outputs.atomic_file import write_atomically
    target = tmp_path / "elsewhere.txt"
    target.write_text("precious")
    (tmp_path / "results.json.tmp").symlink_to(target)
    write_atomically(tmp_path / "results.json", "{}")
    assert target.read_text() == "precious" and (tmp_path / "results.json").read_text() == "{}"


# ------------------------------------------------------------------------------- item 9: files of the wrong shape
def _plant(path: Path, kind: str) -> None:
    path.unlink(missing_ok=True)
    if kind == "fifo":
        os.mkfifo(path)
    elif kind == "dev_zero":
        path.symlink_to("/dev/zero")
    elif kind == "nested":
        path.write_text("[" * 100_000)
    elif kind == "ranks":  # blocks nested as deep as json.loads allows
        inner = '{"ranks": [' * 900 + "{}" + "]}" * 900
        path.write_text('{"results": {}, "config": {}, "profile": ' + inner + "}")


@pytest.mark.parametrize("kind", ["fifo", "dev_zero", "nested", "ranks"])
def test_a_results_json_that_is_a_fifo_a_device_or_nested_is_one_line_for_report_and_sweep(finished, tmp_path,
                                                                                        capsys, kind):
    """Was: a FIFO hung `report`, /dev/zero filled memory, 100,000 `[` was a RecursionError traceback."""
    run = copy_of(finished, tmp_path)
    _plant(run / "results.json", kind)
    with pytest.raises(ResultsFileError):
        RunResults.read(run)
    assert cli("report", "--inputs", run, "--output_path", tmp_path / "rep") == 2
    assert "results.json" in one_error(capsys)


@pytest.mark.parametrize("kind", ["fifo", "dev_zero", "nested"])
def test_a_run_config_json_of_the_wrong_kind_does_not_stop_a_resume(finished, tmp_path, capsys, kind):
    """Was: 100,000 `[` in run_config.json made the resume a RecursionError traceback; a FIFO hung it. The
    records' hashes still say whose folder it is, so the resume goes on and writes the file again."""
    run = copy_of(finished, tmp_path)
    if kind == "dev_zero":
        (run / "run_config.json").unlink()
        (run / "run_config.json").symlink_to("/dev/zero")
        assert cli("run", "--output_path", run, *COMMON) == 2  # a link is refused (item 7)
        assert "is a symbolic link" in one_error(capsys)
        return
    _plant(run / "run_config.json", kind)
    assert cli("run", "--output_path", run, *COMMON) == 0
    assert json.loads((run / "run_config.json").read_text())["config_hash"]


def test_a_run_config_whose_config_is_a_list_is_one_line(finished, tmp_path, capsys):
    run = copy_of(finished, tmp_path)
    (run / "run_config.json").write_text(json.dumps({"config_hash": "0" * 16, "config": [1, 2]}))
    assert cli("run", "--output_path", run, *COMMON) == 2
    assert "different config" in one_error(capsys)


# ------------------------------------------------------------------------------- item 13: names over 255 bytes
def test_a_run_output_path_with_a_300_character_name_is_one_line(tmp_path, capsys):
    """Was: OSError ENAMETOOLONG traceback from Path.exists."""
    assert cli("run", "--output_path", tmp_path / ("r" * 300), *COMMON) == 2
    assert "cannot create the folder" in one_error(capsys)


def test_a_300_character_variant_name_gets_a_capped_folder_and_the_sweep_goes_on(tmp_path, capsys):
    """Was: the sweep stopped at that row with ENAMETOOLONG, and no report was written."""
    long_name = "T-araVLN" + " very long variant" * 17
    assert len(slug(long_name)) == MAX_SLUG and slug(long_name) != slug(long_name + "x")
    exp = tmp_path / "exp.toml"
    exp.write_text(f'dataset = "demo"\noutput_path = "{tmp_path / "out"}"\nepisodes = "farm_1"\n'
                   f'bertscore = "off"\nprogress = "off"\n'
                   f'[[variant]]\nname = "{long_name}"\nmodel = "random"\n'
                   f'[[variant]]\nname = "Fixed"\nmodel = "fixed"\n')
    assert main(["sweep", "--config", str(exp)]) == 0
    assert (tmp_path / "out" / slug(long_name) / "results.json").exists()
    assert (tmp_path / "out" / "report" / "index.html").exists()


# ------------------------------------------------------------------------------- item 16: conflicting duplicates
def test_two_parts_with_different_records_of_one_episode_are_reported(finished, tmp_path, caplog):
    """Was: the later part's record silently won."""
    run = copy_of(finished, tmp_path)
    lines = (run / "samples_a2a.jsonl").read_text().splitlines(keepends=True)
    first = json.loads(lines[0])
    other = {**first, "SR": 1 - first["SR"]}
    (run / "samples_a2a.jsonl").write_text("".join(lines[1:]))
    (run / "samples.rank0.jsonl").write_text(json.dumps(first) + "\n")
    (run / "samples.rank1.jsonl").write_text(json.dumps(other) + "\n" + lines[1])
    with caplog.at_level(logging.WARNING, logger="taravln_local"):
        fold_part_files(run)
    conflicts = [r.getMessage() for r in caplog.records if "hold different records" in r.getMessage()]
    assert len(conflicts) == 1 and conflicts[0].startswith(first["episode_id"] + ":")
    assert "samples.rank0.jsonl" in conflicts[0] and "samples.rank1.jsonl" in conflicts[0]


def test_the_same_record_in_two_parts_is_no_conflict(finished, tmp_path, caplog):
    run = copy_of(finished, tmp_path)
    line = (run / "samples_a2a.jsonl").read_text().splitlines(keepends=True)[0]
    (run / "samples.rank0.jsonl").write_text(line)
    (run / "samples.rank1.jsonl").write_text(line)
    with caplog.at_level(logging.WARNING, logger="taravln_local"):
        fold_part_files(run)
    assert not [r for r in caplog.records if "hold different records" in r.getMessage()]


# ------------------------------------------------------------------------------- Also: the guided budget
def test_a_stage_whose_grammar_outgrows_its_budget_is_warned_once_and_in_the_table(tmp_path, capsys, caplog):
    """Was: nothing said that six grammar-valid subtasks do not fit 512 tokens; the answer was cut."""
    assert grammar_tokens("stl") > 1024 and over_budget({"stl": 4096, "decide": 256}) == {}
    with caplog.at_level(logging.WARNING, logger="taravln_local"):
        assert cli("run", "--output_path", tmp_path / "g", *COMMON, "--guided", "on",
                   "--gen_kwargs", "max_new_tokens=100") == 0
    warned = [r.getMessage() for r in caplog.records if "outgrow their token budget" in r.getMessage()]
    bound = grammar_tokens("decide")
    assert len(warned) == 1 and f"decide grammar allows up to {bound:,} tokens, budget 100" in warned[0]
    table = capsys.readouterr().out
    assert f"decide grammar allows up to {bound:,} tokens, budget 100" in table and "stl grammar" not in table
    assert cli("run", "--output_path", tmp_path / "plain", *COMMON, "--guided", "on") == 0
    assert "outgrow" not in capsys.readouterr().out  # random: no stl asked; decide's 256 fits
