"""Config files with wrong value types, and secrets in model_args (issue 7, items 9 and 11).

Each bad value is one line on stderr and exit 2 -- no traceback, and nothing written to the output folder;
lists and tables are accepted where the flag takes a list or k=v options. A model_arg that looks like a
credential is refused before anything is written, so it reaches neither run_config.json nor results.json.
"""

from __future__ import annotations

import pytest

from helpers import read_results
from taravln_local.eval.cli import main

BASE = 'dataset = "demo"\nmodel = "random"\nbertscore = "off"\n'


def _write(tmp_path, body: str, name: str = "c.toml"):
    path = tmp_path / name
    path.write_text(body)
    return path


@pytest.mark.parametrize("line, message", [
    ('batch_size = "abc"', "batch_size must be an integer; got 'abc' (str)"),
    ("principles = 5", "principles must be a string or a list of strings; got 5 (int)"),
    ("model_args = 3", "model_args must be a string or a table of options; got 3 (int)"),
    ("limit = true", "limit must be an integer; got True (bool)"),
    ("seed = 1.5", "seed must be an integer; got 1.5 (float)"),
    ('export_upstream = "yes"', "export_upstream must be true or false; got 'yes' (str)"),
    ("early_stop = 1", 'early_stop must be true or false (or "on"/"off"); got 1 (int)'),
    ('guided = "yes"', 'guided must be true or false (or "on"/"off"); got \'yes\' (str)'),
    ('gen_kwargs = "max_new_tokens=many"', "--gen_kwargs max_new_tokens must be an integer; got 'many'"),
    ("gen_kwargs = {max_tokens = 64}", "--gen_kwargs: unknown settings ['max_tokens']"),
    ("max_new_tokens = 1.5", "--gen_kwargs max_new_tokens must be an integer; got 1.5"),
    ('scenes = ["farm", 3]', "scenes: a list must hold strings without commas"),
    ("model_args = {seed = [1]}", "model_args.seed: option values must be strings or numbers"),
])
def test_a_wrong_value_type_is_one_line_and_exit_2(tmp_path, capsys, line, message):
    out = tmp_path / "o"
    config = _write(tmp_path, BASE + f'output_path = "{out}"\n' + line + "\n")
    assert main(["run", "--config", str(config)]) == 2
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0]
    assert not out.exists()


def test_lists_and_tables_are_accepted_where_the_flag_takes_them(tmp_path):
    out = tmp_path / "o"
    config = _write(tmp_path, BASE + f'output_path = "{out}"\nscenes = ["farm", "forest"]\n'
                              'model_args = {seed = 4}\nprinciples = ["IR", "ER"]\n')
    assert main(["run", "--config", str(config)]) == 0
    cfg = read_results(out)["config"]
    assert (cfg["scenes"], cfg["model_args"], cfg["principles"]) == ("farm,forest", "seed=4", "IR,ER")
    same = tmp_path / "o2"
    assert main(["run", "--dataset", "demo", "--model", "random", "--bertscore", "off", "--output_path", str(same),
                 "--scenes", "farm,forest", "--model_args", "seed=4", "--principles", "IR,ER"]) == 0
    assert read_results(same)["config"]["hash"] == cfg["hash"]


@pytest.mark.parametrize("text, name, message", [
    ("[1, 2]", "c.json", "the top level must be a table of options (an object in JSON); got list"),
    ('{"run": 5}', "c.json", "got int"),
    ("dataset = ", "c.toml", "cannot parse"),
])
def test_a_config_file_of_the_wrong_shape_is_one_line(tmp_path, capsys, text, name, message):
    assert main(["run", "--config", str(_write(tmp_path, text, name))]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1


def test_score_config_types_are_checked_too(tmp_path, capsys):
    config = _write(tmp_path, f'dataset = "demo"\nruns = "{tmp_path}"\noutput_path = "{tmp_path / "s"}"\n'
                              "bertscore_layers = \"six\"\n")
    assert main(["score", "--config", str(config)]) == 2
    assert "bertscore_layers must be an integer" in capsys.readouterr().err


# ------------------------------------------------------------------------------- item 11: secrets
@pytest.mark.parametrize("args, phrase", [
    ("base_url=http://127.0.0.1:9/v1,api_key=SECRET123", "api_key= names a secret"),
    ("base_url=http://user:hunter2@example.org/v1", "base_url= has credentials in its URL"),
    ("base_url=http://127.0.0.1:9/v1,token=abc", "token= names a secret"),
    ("base_url=http://127.0.0.1:9/v1,extra_body=sk-abcdefghijklmnop", "extra_body= holds what looks like a key"),
])
def test_secret_looking_model_args_are_refused_before_anything_is_written(tmp_path, capsys, args, phrase):
    out = tmp_path / "o"
    assert main(["run", "--dataset", "demo", "--model", "openai", "--model_args", args,
                 "--output_path", str(out)]) == 2
    err = capsys.readouterr().err
    assert phrase in err and "api_key_env=VAR" in err
    assert "SECRET123" not in err and "hunter2" not in err
    assert not out.exists()


def test_secret_looking_llm_model_args_and_config_files_are_refused(tmp_path, capsys):
    config = _write(tmp_path, BASE + f'output_path = "{tmp_path / "o"}"\nllm_model = "openai"\n'
                              'llm_model_args = {api_key = "SECRET123"}\n')
    assert main(["run", "--config", str(config)]) == 2
    err = capsys.readouterr().err
    assert "--llm_model_args: api_key= names a secret" in err and "SECRET123" not in err


def test_naming_the_variable_is_fine(tmp_path):
    from taravln_local.config.secret_args import secret_problems

    assert secret_problems({"api_key_env": "MY_KEY", "base_url": "https://api.example.org/v1", "llm": "qwen"}) == []


# ------------------------------------------------------------------- issue 29: every number ranged
@pytest.mark.parametrize("body, name, message", [
    ("seed = 18446744073709551616", "c.toml", "--seed must be an integer in [0, 9223372036854775807]; got 18446744073709551616"),
    ("seed = " + "7" * 5000, "c.toml", "cannot parse (an integer of more than 4,300 digits"),
    ("gen_kwargs = {temperature = inf}", "c.toml", "--gen_kwargs temperature must be 0 or in [0.01, 100] (0: greedy); got inf"),
    ("gen_kwargs = {temperature = nan}", "c.toml", "got nan"),
    ("llm_gen_kwargs = {temperature = 0.7, repetition_penalty = inf}", "c.toml",
     "--llm_gen_kwargs repetition_penalty must be in [0.01, 100]; got inf"),
    ("max_new_tokens = 0", "c.toml", "--gen_kwargs max_new_tokens must be an integer in [1, 32768]; got 0"),
    ("llm_max_new_tokens = 1000000000000", "c.toml", "max_new_tokens must be an integer in [1, 32768]; got 1000000000000"),
    ('model_args = "seed=18446744073709551616"', "c.toml", "random: seed must be an integer in [0, 9223372036854775807]"),
    ('{"gen_kwargs": {"temperature": Infinity}}', "c.json", "temperature must be 0 or in [0.01, 100] (0: greedy); got inf"),
    ('{"gen_kwargs": {"temperature": 1e999}}', "c.json", "got inf"),
    ('{"seed": ' + "1" * 5000 + "}", "c.json", "cannot parse (an integer of more than 4,300 digits"),
    ("bertscore_layers = -1", "c.toml", "--bertscore_layers must be an integer in [0, 1024]; got -1"),
])
def test_a_number_out_of_its_range_in_a_config_file_is_one_line_and_nothing_is_written(tmp_path, capsys, body, name,
                                                                                      message):
    out = tmp_path / "o"
    if name.endswith(".json"):
        text = body[:-1] + f', "dataset": "demo", "model": "random", "bertscore": "off", "output_path": "{out}"}}'
    else:
        text = BASE + f'output_path = "{out}"\n' + body + "\n"
    assert main(["run", "--config", str(_write(tmp_path, text, name))]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0] and len(lines[0]) < 400
    assert not out.exists()


@pytest.mark.parametrize("model, args, message", [
    ("vllm", "vlm=x,gpu_memory_utilization=nan", "vllm: gpu_memory_utilization must be in (0, 1], got nan"),
    ("vllm", "vlm=x,kv_cache_gb=inf", "vllm: kv_cache_gb must be in (0, 65536], got inf"),
    ("vllm", "vlm=x,max_num_seqs=99999999999999999999", "vllm: max_num_seqs must be an integer in [1, 1048576]"),
    ("hf", "vlm=x,max_pixels=99999999999999999999", "hf: max_pixels must be an integer in [1, 2147483647]"),
    ("openai", "model=m,max_response_mb=inf", "openai: max_response_mb must be in [0.001, 4096], got inf"),
    ("openai", "model=m,timeout=nan", "openai: timeout must be in [0.001, 86400], got nan"),
    ("random", "seed=1,seed=2", "--model_args: model_args key 'seed' is given twice"),
])
def test_a_model_arg_out_of_its_range_is_one_line_before_the_folder_exists(tmp_path, capsys, model, args, message):
    """Issue 29, item 13 and the model_args of every backend: vLLM's NaN / infinity were an OverflowError or
    ValueError traceback inside the engine's constructor; openai's infinite max_response_mb one in its settings."""
    out = tmp_path / "o"
    assert main(["run", "--dataset", "demo", "--model", model, "--model_args", args, "--bertscore", "off",
                 "--output_path", str(out)]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0]
    assert not out.exists()  # checked while the run is planned: not even the folder's lock file
