"""Secrets by other doors, ``first_requests.json`` read like every other folder file, huge integers in folder
files, and config files that lose keys silently (issue 29, items 4, 5, 8 and 12, and duplicate JSON keys).

- item 4: a key in the ``base_url`` path, query (``?sig=``, ``?X-Amz-Signature=``) or fragment, or anywhere in
  ``extra_body`` (inline or ``@file``) passed the credential check and was written to run_config.json,
  results.json and first_requests.json; a ``#fragment`` also sent every request to ``/v1``. Each is one line,
  exit 2, and no file of the folder holds the key.
- item 5: a FIFO named ``first_requests.json`` hung the run after results.json, 100,000 ``[`` and a 6 GB file
  were read, a directory was a traceback and a stray ``.tmp``.
- item 8: an integer of over 4,300 digits (Python's int max str digits) in results.json, run_config.json or a
  ``--config`` file was a ``ValueError`` traceback.
- item 12: keys beside a ``[run]`` table were dropped: ``gen_kwargs = {temperature = 0.7}`` above ``[run]`` ran
  greedy. A JSON config's duplicate key won silently.
"""

from __future__ import annotations

import contextlib
import json
import os
import threading
from pathlib import Path

import pytest

from helpers import copy_of
from taravln_local.backends.base import BackendError
from taravln_local.backends.credentials import url_credentials
from taravln_local.backends.openai_chat import create
from taravln_local.config.run_config import load_config_file
from taravln_local.errors import UsageError
from taravln_local.eval.cli import main
from taravln_local.outputs.atomic_file import write_atomically
from taravln_local.outputs.first_requests_file import MAX_FIRST_REQUESTS_BYTES
from taravln_local.outputs.results import ResultsFileError, RunResults

COMMON = ["--dataset", "demo", "--model", "random", "--bertscore", "off", "--progress", "off", "--limit", "2"]
SECRET = "sk-live-0123456789abcdefXYZ"
HUGE = "9" * 5000  # over Python's 4,300-digit limit on int <-> str


def cli(*args: object) -> int:
    return main([str(a) for a in args])


def one_error(capsys) -> str:
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    errors = [line for line in err if line.startswith("error: ")]
    assert len(errors) == 1 and not any("Traceback" in line for line in err), err
    return errors[0]


def files_holding(folder: Path, text: str) -> list[str]:
    """The files under ``folder`` whose bytes contain ``text`` (none when the folder does not exist)."""
    if not folder.exists():
        return []
    return [str(p) for p in folder.rglob("*") if p.is_file() and text.encode() in p.read_bytes()]


@pytest.fixture(scope="module")
def finished(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("secret_doors") / "base"
    assert cli("run", "--output_path", out, *COMMON) == 0
    return out


def finishes(fn, fifo: Path, timeout: float = 30.0) -> BaseException | None:
    """``fn()``'s exception (or None); a call still blocked on ``fifo`` after ``timeout`` is released and fails
    the test (the old code opened the FIFO and waited for a writer forever)."""
    box: dict = {}

    def target() -> None:
        try:
            box["result"] = fn()
            box["exc"] = None
        except BaseException as exc:  # noqa: BLE001 -- handed to the test
            box["exc"] = exc

    thread = threading.Thread(target=target, daemon=True)
    thread.start()
    thread.join(timeout)
    if thread.is_alive():
        with contextlib.suppress(OSError):
            os.close(os.open(fifo, os.O_WRONLY | os.O_NONBLOCK))
        thread.join(10)
        pytest.fail(f"blocked for {timeout:.0f} s on the FIFO {fifo.name}")
    return box["exc"]


# ----------------------------------------------------------------------------- item 4: secrets by other doors
@pytest.mark.parametrize("flags", [
    ["--model_args", f"model=m,base_url=http://127.0.0.1:9/v1#{SECRET}"],
    ["--model_args", f"model=m,base_url=http://127.0.0.1:9/v1#access_token={SECRET}"],
    ["--model_args", f"model=m,base_url=http://127.0.0.1:9/{SECRET}/v1"],
    ["--model_args", f"model=m,base_url=http://127.0.0.1:9/v1?sig={SECRET}"],
    ["--model_args", f"model=m,base_url=https://bucket.example/v1?X-Amz-Signature={SECRET}"],
    ["--model_args", f"model=m,base_url=https://api.example/v1?signature={SECRET}"],
    ["--model_args", f"model=m,base_url=https://fn.example/api?code={SECRET}"],
    ["--model_args", f"model=m,base_url=http://127.0.0.1:9/v1?x={SECRET}"],
    ["--model_args", 'model=m,extra_body={"priority": "%s"}' % SECRET],
    ["--model_args", 'model=m,extra_body={"%s": 1}' % SECRET],
    ["--model_args", 'model=m,extra_body={"metadata": ["https://h.example/x?sig=%s"]}' % SECRET],
    ["--model", "random", "--llm_model", "openai", "--llm_model_args", f"model=m,base_url=http://h:9/{SECRET}"],
], ids=["fragment", "fragment-token", "path", "query-sig", "query-amz", "query-signature", "query-code",
        "query-value", "extra-body-value", "extra-body-key", "extra-body-url", "llm-model-args"])
def test_a_key_through_any_door_is_refused_before_anything_is_written(tmp_path, capsys, flags):
    out = tmp_path / "o"
    assert cli("run", "--dataset", "demo", "--model", "openai", *flags, "--output_path", out) == 2
    line = one_error(capsys)
    assert "credentials" in line and "api_key_env" in line and SECRET not in line
    assert not out.exists()


def test_a_key_in_an_extra_body_file_is_refused_before_the_folder_is_claimed(tmp_path, capsys):
    body = tmp_path / "body.json"
    body.write_text(json.dumps({"chat_template_kwargs": {"tags": ["ok", f"Bearer {SECRET}"]}}))
    out = tmp_path / "o"
    assert cli("run", "--dataset", "demo", "--model", "openai", "--model_args", f"model=m,extra_body=@{body}",
               "--output_path", out) == 2
    line = one_error(capsys)
    assert "extra_body may not carry credentials (chat_template_kwargs.tags[1])" in line and SECRET not in line
    assert files_holding(out, SECRET) == [] and not (out / "run_config.json").exists()


@pytest.mark.parametrize("args", [
    {"base_url": f"http://127.0.0.1:9/{SECRET}/v1"},
    {"base_url": f"http://127.0.0.1:9/v1?sig={SECRET}"},
    {"base_url": f"http://127.0.0.1:9/v1#{SECRET}"},
    {"extra_body": json.dumps({"priority": SECRET})},
    {"llm": SECRET},
], ids=["path", "sig", "fragment", "extra-body-value", "value"])
def test_backends_built_directly_refuse_the_same_doors_without_echo(args):
    with pytest.raises(BackendError, match="credentials") as info:
        create({"model": "m", **args}, frozenset({"translate"}))
    assert SECRET not in str(info.value) and "\n" not in str(info.value)


def test_a_base_url_with_a_fragment_is_refused_since_every_request_would_go_before_it(tmp_path, capsys):
    """Was: ``http://h/v1#x`` + ``/chat/completions`` posted every request to ``/v1``."""
    with pytest.raises(BackendError, match="may not have a #fragment") as info:
        create({"model": "m", "base_url": "http://127.0.0.1:9/v1#dev"}, frozenset({"translate"}))
    assert "#dev" not in str(info.value)
    out = tmp_path / "o"
    assert cli("run", "--dataset", "demo", "--model", "openai", "--model_args",
               "model=m,base_url=http://127.0.0.1:9/v1#dev", "--output_path", out) == 2
    assert "may not have a #fragment" in one_error(capsys)
    assert not (out / "run_config.json").exists()


@pytest.mark.parametrize("url", ["https://s.blob.example/c?sv=2024&sig=abc", "https://b.s3.example/o?X-Amz-Signature=ab",
                                 "https://g.example/o?X-Goog-Signature=ab", "https://h.example/v1?token=ab",
                                 "https://h.example/v1?key=ab", "https://h.example/v1?access_token=ab",
                                 "https://h.example/v1?X-Amz-Security-Token=ab", "https://h.example/v1#access_token=ab"])
def test_signed_url_parameters_count_as_credentials(url):
    assert url_credentials(url) is not None


@pytest.mark.parametrize("url", ["http://127.0.0.1:8000/v1", "https://api.openai.com/v1", "http://gpu-3.lan:8000/v1",
                                 "https://h.example/openai/deployments/sk-m/v1", "https://h.example/v1?api-version=2"])
def test_honest_urls_pass(url):
    assert url_credentials(url) is None


# ------------------------------------------------------------------ item 5: first_requests.json read guarded
def _plant(path: Path, kind: str) -> None:
    path.unlink(missing_ok=True)
    if kind == "fifo":
        os.mkfifo(path)
    elif kind == "nested":
        path.write_text("[" * 100_000)
    elif kind == "huge":  # sparse: costs no disk
        with open(path, "wb") as f:
            f.truncate(MAX_FIRST_REQUESTS_BYTES + 1)
    elif kind == "long-int":
        path.write_text('{"config_hash": ' + HUGE + "}")


@pytest.mark.parametrize("kind", ["fifo", "nested", "huge", "long-int"])
def test_a_first_requests_json_that_is_a_fifo_nested_or_huge_is_written_again(tmp_path, capsys, kind):
    """Was: a FIFO hung the run after results.json (folder locked); 100,000 `[` was a RecursionError traceback;
    a 6 GB file was read whole. (A folder with the file alone: ``--no-resume`` would delete it unread.)"""
    run = tmp_path / "run"
    run.mkdir()
    path = run / "first_requests.json"
    _plant(path, kind)
    got: dict = {}
    exc = finishes(lambda: got.update(rc=cli("run", "--output_path", run, *COMMON)), path)
    assert exc is None and got["rc"] == 0, exc
    assert "first_requests.json: unreadable" in capsys.readouterr().err
    written = json.loads(path.read_text())
    assert written["config_hash"] == json.loads((run / "run_config.json").read_text())["config_hash"]
    assert list(written["stages"]) == ["decide"]  # --model random: the navigator is the only model called


@pytest.mark.parametrize("name", ["first_requests.json", "results.json", "run_config.json"])
def test_a_directory_where_a_run_writes_a_file_is_refused_before_the_run(finished, tmp_path, capsys, name):
    """Was: every episode ran, then an IsADirectoryError traceback and a stray NAME.tmp."""
    run = copy_of(finished, tmp_path)
    before = json.loads((run / "run_config.json").read_text()) if name != "run_config.json" else None
    (run / name).unlink()
    (run / name).mkdir()
    assert cli("run", "--output_path", run, "--no-resume", *COMMON) == 2
    assert one_error(capsys) == (f"error: {run / name} is a directory; a run writes only plain files of its own "
                                 "folder -- remove it or choose another --output_path")
    assert (run / name).is_dir() and not list(run.glob("*.tmp"))
    if before is not None:
        assert json.loads((run / "run_config.json").read_text()) == before  # the folder was not claimed


def test_a_failed_atomic_write_leaves_no_tmp(tmp_path):
    (tmp_path / "results.json").mkdir()
    with pytest.raises(IsADirectoryError):
        write_atomically(tmp_path / "results.json", "{}")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["results.json"]


# --------------------------------------------------------------------- item 8: integers over 4,300 digits
def _with_long_int(path: Path) -> None:
    text = path.read_text()
    assert '"limit": 2' in text
    path.write_text(text.replace('"limit": 2', f'"limit": {HUGE}', 1))


def test_a_long_integer_in_results_json_is_one_line_for_report_and_unread_by_score(finished, tmp_path, capsys):
    """Was: a ValueError traceback (Exceeds the limit (4300 digits) for integer string conversion). ``score
    --runs`` scores the records of a folder whose results.json is unusable, as for any unreadable one."""
    run = copy_of(finished, tmp_path)
    _with_long_int(run / "results.json")
    with pytest.raises(ResultsFileError, match="a number too long to read"):
        RunResults.read(run)
    assert cli("report", "--inputs", run, "--output_path", tmp_path / "rep") == 2
    line = one_error(capsys)
    assert "results.json" in line and "a number too long to read" in line
    assert not (tmp_path / "rep").exists()
    assert cli("score", "--dataset", "demo", "--runs", run, "--output_path", tmp_path / "s", "--bertscore", "off") == 0
    assert json.loads((tmp_path / "s" / "results.json").read_text())["n-samples"]["effective"] == 2


def test_a_long_integer_in_run_config_json_does_not_stop_a_resume(finished, tmp_path, capsys):
    """Like 100,000 `[`: the file is unreadable, the records' hashes say whose folder it is, it is written again."""
    run = copy_of(finished, tmp_path)
    _with_long_int(run / "run_config.json")
    assert cli("run", "--output_path", run, *COMMON) == 0
    assert json.loads((run / "run_config.json").read_text())["config"]["limit"] == 2


@pytest.mark.parametrize("name, body", [
    ("c.json", '{"dataset": "demo", "model": "random", "seed": %s}' % HUGE),
    ("c.toml", 'dataset = "demo"\nmodel = "random"\nseed = %s\n' % HUGE),
])
def test_a_long_integer_in_a_config_file_is_one_line(tmp_path, capsys, name, body):
    (tmp_path / name).write_text(body)
    out = tmp_path / "o"
    assert cli("run", "--config", tmp_path / name, "--output_path", out) == 2
    assert "cannot parse (an integer of more than 4,300 digits; no option takes one)" in one_error(capsys)
    assert not out.exists()


def test_a_long_integer_in_the_authors_layout_aborts_its_episode_for_score(tmp_path, capsys):
    """``score --runs`` of the authors' layout (``runs/<exp>/<episode>/predict.json``): was a ValueError traceback."""
    out = tmp_path / "up"
    assert cli("run", "--output_path", out, "--export_upstream", *COMMON) == 0
    predict = out / "runs" / "taravln_local" / "farm_1" / "predict.json"
    text = predict.read_text()
    assert '"judge": "False"' in text
    predict.write_text(text.replace('"judge": "False"', f'"judge": {HUGE}', 1))
    assert cli("score", "--dataset", "demo", "--runs", predict.parent.parent, "--output_path", tmp_path / "s",
               "--bertscore", "off") == 0
    assert ("farm_1: predict.json: unreadable JSON (Exceeds the limit (4300 digits) for integer string conversion)"
            in capsys.readouterr().err)
    assert json.loads((tmp_path / "s" / "results.json").read_text())["n-samples"]["effective"] == 1


# ------------------------------------------------------------ item 12: keys beside [run]; duplicate JSON keys
@pytest.mark.parametrize("name, body, stray", [
    ("c.toml", 'gen_kwargs = {temperature = 0.7}\n[run]\ndataset = "demo"\nmodel = "random"\n', ["gen_kwargs"]),
    ("c.toml", 'seed = 3\nlimit = 1\n[run]\ndataset = "demo"\nmodel = "random"\n', ["limit", "seed"]),
    ("c.json", '{"run": {"dataset": "demo", "model": "random"}, "seed": 3}', ["seed"]),
])
def test_keys_beside_a_run_table_are_refused_naming_them(tmp_path, capsys, name, body, stray):
    """Was: dropped silently -- the temperature above [run] gave a greedy run."""
    (tmp_path / name).write_text(body)
    out = tmp_path / "o"
    assert cli("run", "--config", tmp_path / name, "--output_path", out) == 2
    assert f"keys beside the [run] table are not read: {stray}" in one_error(capsys)
    assert not out.exists()


def test_a_run_table_alone_and_a_flat_file_both_still_load(tmp_path):
    (tmp_path / "table.toml").write_text('[run]\ndataset = "demo"\ngen_kwargs = {temperature = 0.7}\n')
    (tmp_path / "flat.toml").write_text('dataset = "demo"\ngen_kwargs = {temperature = 0.7}\n')
    assert load_config_file(str(tmp_path / "table.toml")) == load_config_file(str(tmp_path / "flat.toml")) == {
        "dataset": "demo", "gen_kwargs": {"temperature": 0.7}}


@pytest.mark.parametrize("body, key", [
    ('{"dataset": "demo", "model": "random", "seed": 1, "seed": 2}', "seed"),
    ('{"dataset": "demo", "model": "random", "gen_kwargs": {"temperature": 0.7, "temperature": 0}}', "temperature"),
    ('{"run": {"dataset": "demo", "model": "random"}, "run": {"dataset": "demo", "model": "fixed"}}', "run"),
])
def test_a_key_given_twice_in_a_json_config_is_refused(tmp_path, capsys, body, key):
    """Was: the last one won silently (TOML already refuses a key given twice)."""
    (tmp_path / "c.json").write_text(body)
    out = tmp_path / "o"
    assert cli("run", "--config", tmp_path / "c.json", "--output_path", out) == 2
    assert f"key '{key}' is given twice; give each key once" in one_error(capsys)
    assert not out.exists()
    with pytest.raises(UsageError, match="cannot parse"):  # TOML: refused by the parser
        (tmp_path / "c.toml").write_text('dataset = "demo"\nseed = 1\nseed = 2\n')
        load_config_file(str(tmp_path / "c.toml"))
