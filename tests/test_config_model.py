"""The config model (issue 18, item 3): options declared once and shared by run, score and sweep; real bools
that still read and write on/off; one generation argument per role; list fields parsed by one function;
episode selection in one place. What a run writes and hashes is pinned in test_identity.py."""

from __future__ import annotations

import ast
import json
from dataclasses import fields
from pathlib import Path

import pytest

from taravln_local.config.run_config import RunConfig, config_from_args
from taravln_local.config.fields import spec_of, split_list
from taravln_local.data.selection import EpisodeSelection
from taravln_local.eval.cli import build_parser
from taravln_local.config.gen_kwargs import GenKwargs
from taravln_local.commands.score_command import ScoreConfig
from taravln_local.commands.sweep_command import SweepConfig

BASE = ["run", "--dataset", "demo", "--output_path", "out", "--model", "random"]


def parse(*args: str, config: Path | None = None) -> RunConfig:
    extra = ["--config", str(config)] if config else []
    return config_from_args(build_parser().parse_args([*BASE, *args, *extra]), RunConfig)


def write(tmp_path: Path, body: str) -> Path:
    path = tmp_path / "c.toml"
    path.write_text(body)
    return path


# -------------------------------------------------------------------------------------------- switches
@pytest.mark.parametrize("args, value", [
    ((), False), (("--guided",), True), (("--guided", "on"), True), (("--guided", "off"), False),
    (("--no-guided",), False), (("--guided", "--no-guided"), False),
])
def test_guided_is_a_bool_with_every_old_and_new_spelling(args, value):
    cfg = parse(*args)
    assert cfg.guided is value and cfg.to_dict()["guided"] == ("on" if value else "off")


@pytest.mark.parametrize("line, value", [("guided = true", True), ('guided = "on"', True),
                                         ("guided = false", False), ('guided = "off"', False)])
def test_a_config_file_gives_a_switch_as_a_bool_or_as_on_off(tmp_path, line, value):
    assert parse(config=write(tmp_path, line + "\n")).guided is value


def test_every_switch_reads_the_old_spelling_and_writes_it():
    cfg = parse("--translator", "off", "--early_stop", "off", "--resume", "off", "--bertscore", "off")
    assert (cfg.translator, cfg.early_stop, cfg.resume, cfg.bertscore) == (False, False, False, False)
    assert [cfg.to_dict()[k] for k in ("translator", "early_stop", "resume", "bertscore")] == ["off"] * 4
    assert RunConfig(dataset="demo", output_path="o", model="random", translator="off").translator is False


def test_a_negated_switch_takes_no_value(capsys):
    with pytest.raises(SystemExit) as exc:
        build_parser().parse_args([*BASE, "--no-guided", "on"])
    assert exc.value.code == 2 and "--no-guided takes no value" in capsys.readouterr().err


def test_sweep_and_score_switches_are_bools_too():
    sweep = build_parser().parse_args(["sweep", "--config", "x.toml", "--report", "off", "--no-resume"])
    assert sweep.report is False and sweep.resume is False
    assert SweepConfig(config="x.toml", report="on").report is True
    score = ScoreConfig(dataset="demo", runs="r", output_path="s")
    assert score.bertscore is False and score.to_dict()["bertscore"] == "off"  # score's own default: off


# --------------------------------------------------------------------------------- generation settings
def test_gen_kwargs_and_the_old_budget_flags_and_keys_are_one_setting(tmp_path):
    spellings = [parse("--gen_kwargs", "max_new_tokens=192", "--llm_gen_kwargs", "max_new_tokens=512"),
                 parse("--max_new_tokens", "192", "--llm_max_new_tokens", "512"),
                 parse(config=write(tmp_path, "max_new_tokens = 192\nllm_max_new_tokens = 512\n")),
                 parse(config=write(tmp_path, 'gen_kwargs = {max_new_tokens = 192}\n'
                                              'llm_gen_kwargs = "max_new_tokens=512"\n')),
                 RunConfig(dataset="demo", output_path="out", model="random", max_new_tokens=192,
                           llm_max_new_tokens=512)]
    for cfg in spellings:
        assert (cfg.gen_kwargs, cfg.llm_gen_kwargs) == (GenKwargs(192), GenKwargs(512))
        written = cfg.to_dict()
        assert (written["max_new_tokens"], written["llm_max_new_tokens"]) == (192, 512)
        assert "gen_kwargs" not in written and "llm_gen_kwargs" not in written


def test_the_command_line_wins_over_the_file_setting_by_setting(tmp_path):
    config = write(tmp_path, "max_new_tokens = 64\nllm_gen_kwargs = {max_new_tokens = 96}\n")
    cfg = parse("--gen_kwargs", "max_new_tokens=128", config=config)
    assert (cfg.gen_kwargs.max_new_tokens, cfg.llm_gen_kwargs.max_new_tokens) == (128, 96)
    assert parse("--max_new_tokens", "32", config=config).gen_kwargs.max_new_tokens == 32
    assert parse(config=config).gen_kwargs.max_new_tokens == 64


def test_the_old_budget_flags_still_parse_but_are_not_listed(capsys):
    with pytest.raises(SystemExit):
        build_parser().parse_args(["run", "--help"])
    listed = capsys.readouterr().out
    assert "--gen_kwargs" in listed and "--llm_gen_kwargs" in listed
    assert "--max_new_tokens" not in listed and "--llm_max_new_tokens" not in listed


def test_generation_settings_reach_the_stages():
    from taravln_local.runner.wiring import generation_configs

    gen = generation_configs(parse("--gen_kwargs", "max_new_tokens=7", "--llm_max_new_tokens", "9", "--guided"))
    assert (gen["decide"].max_new_tokens, gen["translate"].max_new_tokens, gen["stl"].max_new_tokens) == (7, 9, 9)
    assert all(g.answer_format is not None for g in gen.values())


def test_a_setting_added_later_is_written_only_when_set():
    from dataclasses import dataclass

    @dataclass(frozen=True)
    class Sampled(GenKwargs):  # what issue 20's one line in GenKwargs amounts to
        temperature: float | None = None

    base = Sampled(256)
    assert base.settings() == {"max_new_tokens": 256}
    assert base.updated("--gen_kwargs", {"temperature": "0.5"}).settings() == {"max_new_tokens": 256,
                                                                               "temperature": 0.5}


# ------------------------------------------------------------------------- one declaration per option
SHARED_WITH_SCORE = ("dataset", "output_path", "protocol", "protocol_variant", "complexity", "scenes", "episodes",
                     "bertscore", "bertscore_model", "bertscore_layers", "follow_links")


def test_score_takes_runs_declarations_and_says_where_it_differs():
    run = {f.name: spec_of(f) for f in fields(RunConfig)}
    score = {f.name: spec_of(f) for f in fields(ScoreConfig)}
    for name in SHARED_WITH_SCORE:
        differs = {k for k in ("default", "help", "choices", "takes", "role", "form")
                   if getattr(run[name], k) != getattr(score[name], k)}
        # run's protocol_variant defaults to the method's own revision (imac for --method imac), and says so
        expected = {"bertscore": {"default"}, "protocol_variant": {"default", "help"}}.get(name, set())
        assert differs == expected, name
    assert (run["protocol_variant"].default, score["protocol_variant"].default) == (None, "tara")


def test_the_config_modules_import_nothing_from_the_runner():
    package = Path(__file__).resolve().parents[1] / "taravln_local"
    for module in ("config/run_config.py", "config/fields.py", "config/sections.py", "config/gen_kwargs.py", "data/selection.py"):
        tree = ast.parse((package / module).read_text(encoding="utf-8"))
        imported = [n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module]
        assert not [m for m in imported if m.startswith("taravln_local.runner")], module


# ------------------------------------------------------------------------------ lists and selection
def test_a_list_field_keeps_its_written_text_and_is_split_in_one_place(tmp_path):
    cfg = parse(config=write(tmp_path, 'scenes = ["farm", "forest"]\nprinciples = "er, ir"\n'))
    assert (cfg.scenes, cfg.scene_list, cfg.principles, cfg.principle_list) == \
        ("farm,forest", ["farm", "forest"], "er, ir", ["IR", "ER"])
    assert split_list(" a, ,b ") == ["a", "b"] and split_list(["a", " b"]) == ["a", "b"] and split_list(None) == []


def test_one_selection_for_run_score_and_report():
    ids = ["farm_1", "farm_2", "forest_1", "garden_1"]
    sel = EpisodeSelection.of("farm,forest", None, 2)
    assert sel.choose(ids) == ["farm_1", "farm_2"] and not sel.wants("garden_1")
    assert EpisodeSelection.of(None, ["garden_1", "farm_9"]).choose(ids) == ["garden_1"]
    assert EpisodeSelection.of(None, "garden_1,farm_9").missing(ids) == ["farm_9"]
    assert EpisodeSelection.of(limit="3").choose(ids) == ids  # a hand-edited limit selects without one
    assert parse("--scenes", "farm", "--limit", "1").selection == EpisodeSelection(frozenset({"farm"}), (), 1)
    score = ScoreConfig(dataset="demo", runs="r", output_path="s", episodes="farm_2")
    assert [e for e in ids if score.wants(e)] == ["farm_2"]


def test_report_selects_the_records_a_run_aggregated():
    import pytest

    from taravln_local.outputs.json_block import ShapeError
    from taravln_local.outputs.results import ResultsConfig
    from taravln_local.record import EpisodeRecord
    from taravln_local.report.inputs import select_records

    by_id = {e: EpisodeRecord(e, e.rsplit("_", 1)[0]) for e in ("forest_1", "farm_10", "farm_2", "garden_1")}
    block = ResultsConfig.from_json(json.loads('{"scenes": "farm,forest", "episodes": null, "limit": 2}'))
    chosen = select_records(by_id, block)
    assert [r.episode_id for r in chosen] == ["farm_10", "farm_2"]  # the first 2 in dataset order, in file order
    odd = ResultsConfig.from_json({"scenes": ["forest"], "episodes": "forest_1,garden_1"})  # a hand-edited block
    assert [r.episode_id for r in select_records(by_id, odd)] == ["forest_1"]
    with pytest.raises(ShapeError, match="limit"):  # a limit that is no number is refused when the file is read
        ResultsConfig.from_json({"limit": True})
