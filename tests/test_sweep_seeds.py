"""Repeats (issue 20 item 3): ``seeds = [0, 1]`` runs each variant once per seed into ``<variant>/seed-<k>``,
each an ordinary run (its own config hash and resume); greedy translations and subtask lists are computed once
for all seeds; a finished sweep run again asks no model anything; ``report`` folds a variant's seeds into one row.

Model calls are counted by spying on the real backends (the replay backend's and the policies' ``chat``).
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from taravln_local.backends import baselines, replay
from taravln_local.data.dataset_root import resolve_dataset_root
from taravln_local.data.demo import RESPONSES_FILE
from taravln_local.eval.cli import main
from taravln_local.sweep.experiment import load_experiment
from tests.test_sweep import spy, stage_counts, write

EPISODES = "farm_1,farm_2,garden_1"


@pytest.fixture()
def responses() -> Path:
    return resolve_dataset_root("demo") / RESPONSES_FILE


def seeded_experiment(tmp_path: Path, responses: Path, seeds: str = "seeds = [0, 1]") -> Path:
    return write(tmp_path / "exp.toml", f"""
dataset = "demo"
output_path = "{tmp_path / 'out'}"
episodes = "{EPISODES}"
bertscore = "off"
{seeds}

[[variant]]
name = "Random"
model = "random"

[[variant]]
name = "Oracle"
model = "replay"
model_args = "responses={responses}"
""")


def test_seeds_run_two_folders_per_variant_and_a_second_sweep_makes_no_call(tmp_path, responses, monkeypatch,
                                                                            capsys):
    exp = seeded_experiment(tmp_path, responses)
    out = tmp_path / "out"
    replay_chat = spy(monkeypatch, replay.ReplayBackend, "chat")
    policy_chat = spy(monkeypatch, baselines._Policy, "chat")
    assert main(["sweep", "--config", str(exp)]) == 0
    for variant in ("random", "oracle"):
        assert sorted(p.name for p in (out / variant).iterdir()) == ["seed-0", "seed-1"]
    configs = {(v, k): json.loads((out / v / f"seed-{k}" / "results.json").read_text())["config"]
               for v in ("random", "oracle") for k in (0, 1)}
    assert {key: c["seed"] for key, c in configs.items()} == {key: key[1] for key in configs}
    assert len({c["hash"] for c in configs.values()}) == 4  # each repeat is a run of its own
    assert all(c["label"] in ("Random", "Oracle") for c in configs.values())
    # greedy translations and subtask lists do not depend on the seed: asked once for both repeats
    counts = stage_counts(replay_chat)
    assert (counts["translate"], counts["stl"]) == (3, 3)
    assert counts["decide"] > 0 and len(policy_chat) > 0
    second = json.loads((out / "oracle" / "seed-1" / "results.json").read_text())["profile"]
    assert (second["translate"]["calls"], second["translate"]["cached_calls"]) == (0, 3)
    # the random baseline draws with each repeat's seed
    actions = [[s["action"] for line in (out / "random" / f"seed-{k}" / "samples_a2a.jsonl").read_text().splitlines()
                for s in json.loads(line)["steps"]] for k in (0, 1)]
    assert actions[0] != actions[1]

    replay_chat.clear()
    policy_chat.clear()
    capsys.readouterr()
    assert main(["sweep", "--config", str(exp)]) == 0
    assert replay_chat == [] and policy_chat == []
    assert capsys.readouterr().out.count("finished earlier") == 4


def test_the_report_folds_a_variants_seeds_into_one_row(tmp_path, responses):
    exp = seeded_experiment(tmp_path, responses)
    assert main(["sweep", "--config", str(exp)]) == 0
    report = tmp_path / "out" / "report"
    rows = list(csv.DictReader((report / "table_comparison.csv").open(encoding="utf-8")))
    assert [r["method"] for r in rows] == ["Random", "Oracle"]
    per_seed = {k: json.loads((tmp_path / "out" / "random" / f"seed-{k}" / "results.json").read_text())
                for k in (0, 1)}
    sr = [per_seed[k]["results"]["all"]["SR"] for k in (0, 1)]
    ne = [per_seed[k]["results"]["all"]["NE"] for k in (0, 1)]
    random_row = rows[0]
    assert float(random_row["all_SR"]) == pytest.approx(sum(sr) / 2)
    assert float(random_row["all_NE"]) == pytest.approx(sum(ne) / 2)
    assert (float(random_row["all_SR_seed_min"]), float(random_row["all_SR_seed_max"])) == (min(sr), max(sr))
    assert [float(random_row[f"all_NE_seed_{k}"]) for k in (0, 1)] == ne
    assert random_row["seeds"] == "0 1"
    md = (report / "table_comparison.md").read_text(encoding="utf-8")
    assert "mean of 2 seeds" in md and "min-max across seeds" in md


def test_sweep_seeds_flag_wins_over_the_file(tmp_path, responses):
    exp = seeded_experiment(tmp_path, responses)
    experiment = load_experiment(exp, seeds=[3, 4, 5])
    assert [v.key for v in experiment.variants][:3] == ["random/seed-3", "random/seed-4", "random/seed-5"]
    assert [Path(v.config.output_path).relative_to(tmp_path / "out").as_posix() for v in experiment.variants][-1] \
        == "oracle/seed-5"
    plain = load_experiment(seeded_experiment(tmp_path, responses, seeds=""))
    assert [v.key for v in plain.variants] == ["random", "oracle"]  # without seeds: one folder, as before


@pytest.mark.parametrize("extra, expected", [
    ("seed = 3", "'seed' and 'seeds' are both set"),
    ('gen_kwargs = "temperature=0.7,seed=3"', "gen_kwargs sets seed=3"),
])
def test_a_repeat_cannot_fix_its_own_seed(tmp_path, responses, extra, expected):
    exp = seeded_experiment(tmp_path, responses, seeds=f"seeds = [0, 1]\n{extra}")
    with pytest.raises(Exception, match=expected):
        load_experiment(exp)


@pytest.mark.parametrize("value, expected", [("[]", "non-empty list"), ("[0, 0]", "names a seed twice"),
                                             ('["a"]', "is not a seed"), ("[-1]", "is not a seed")])
def test_bad_seeds_are_one_line(tmp_path, responses, capsys, value, expected):
    exp = seeded_experiment(tmp_path, responses, seeds=f"seeds = {value}")
    assert main(["sweep", "--config", str(exp)]) == 2
    assert expected in capsys.readouterr().err


@pytest.mark.parametrize("flag, expected", [
    ("²", "--seeds: '²' is not a seed (an integer in [0, 9223372036854775807])"),  # passes isdigit, fails int
    ("1" * 5000, "--seeds: '1111"),  # int() refuses it past 4,300 digits
    ("18446744073709551616", "--seeds: '18446744073709551616' is not a seed"),  # beyond 64 bits
    ("0,-1", "--seeds: '-1' is not a seed"),
])
def test_a_seed_no_backend_can_take_is_one_line_before_anything_runs(tmp_path, responses, capsys, flag, expected):
    """Issue 29, items 1 and 10. Was: a ValueError traceback (² and 5,000 digits), or every episode an internal
    error (hf: Overflow when unpacking long long)."""
    exp = seeded_experiment(tmp_path, responses)
    assert main(["sweep", "--config", str(exp), "--seeds", flag]) == 2
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(err) == 1 and err[0].startswith("error: ") and expected in err[0] and len(err[0]) < 300
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("seeds, expected", [
    ('seeds = ["²"]', "is not a seed"), ("seeds = [18446744073709551616]", "is not a seed (an integer in [0,"),
    ("seeds = [" + "1" * 5000 + "]", "cannot parse (an integer of more than 4,300 digits"),
    ("seed = 18446744073709551616", "--seed must be an integer in [0, 9223372036854775807]"),
    ('gen_kwargs = {temperature = inf}', "--gen_kwargs temperature must be 0 or in [0.01, 100] (0: greedy); got inf"),
    ('gen_kwargs = "temperature=0.7,temperature=0.8"', "'temperature' is given twice"),
])
def test_an_experiment_files_numbers_are_ranged_before_anything_runs(tmp_path, responses, capsys, seeds, expected):
    exp = seeded_experiment(tmp_path, responses, seeds=seeds)
    assert main(["sweep", "--config", str(exp)]) == 2
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(err) == 1 and expected in err[0]
    assert not (tmp_path / "out").exists()


def test_a_model_arg_out_of_range_in_the_last_row_stops_the_sweep_before_the_first_row_runs(tmp_path, responses,
                                                                                            capsys):
    exp = write(tmp_path / "exp.toml", f"""
dataset = "demo"
output_path = "{tmp_path / 'out'}"
episodes = "{EPISODES}"
bertscore = "off"

[[variant]]
name = "Random"
model = "random"

[[variant]]
name = "Engine"
model = "vllm"
model_args = "vlm=tiny:qwen2.5-vl-hd32,kv_cache_gb=inf"
""")
    assert main(["sweep", "--config", str(exp)]) == 2
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(err) == 1 and "variant 'Engine': vllm: kv_cache_gb must be in (0, 65536], got inf" in err[0]
    assert not (tmp_path / "out").exists()
