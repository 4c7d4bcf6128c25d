"""Every shipped config under eval/ loads into valid RunConfigs: the single-run files (a ``[run]`` table) for
``run --config``, the experiment files (``[[variant]]`` tables) for ``sweep --config``, one RunConfig per row.
The experiment files have the paper's rows, and demo.toml is what scripts/demo.sh runs."""

import re
import shlex
import tomllib
from pathlib import Path

import pytest

from taravln_local.cards import load_cards
from taravln_local.config.run_config import RunConfig, config_from_args, load_config_file
from taravln_local.eval.cli import build_parser
from taravln_local.config.identity import config_hash
from taravln_local.roles.prompt_set import PRINCIPLES
from taravln_local.sweep.experiment import load_experiment

REPO = Path(__file__).resolve().parents[1]
CONFIGS = sorted((REPO / "eval").glob("*.toml"))
EXPERIMENTS = [p for p in CONFIGS if "variant" in tomllib.loads(p.read_text())]
SINGLE = [p for p in CONFIGS if p not in EXPERIMENTS]
TRANSLATOR_CARDS = sorted(name for name, card in load_cards().items() if card.role == "translator")


def test_there_are_configs():
    assert len(SINGLE) >= 4
    assert {p.stem for p in EXPERIMENTS} >= {"comparison", "ablation_principles", "ablation_llm", "demo"}


@pytest.mark.parametrize("path", SINGLE, ids=lambda p: p.name)
def test_config_loads(path):
    cfg = RunConfig(**load_config_file(str(path)))
    assert cfg.model in ("hf", "openai", "random", "fixed", "replay")
    assert cfg.dataset and cfg.output_path


@pytest.mark.parametrize("path", EXPERIMENTS, ids=lambda p: p.name)
def test_experiment_loads_into_one_run_config_per_row(path):
    exp = load_experiment(path)
    assert exp.variants
    for v in exp.variants:
        assert isinstance(v.config, RunConfig) and v.config.label == v.name
        assert Path(v.config.output_path) == exp.output_path / v.slug
    assert len({v.slug for v in exp.variants}) == len(exp.variants)


def _llms(path: str) -> dict[str, str]:
    """variant name -> the llm= of its translator backend, for rows that translate"""
    out = {}
    for v in load_experiment(REPO / path).variants:
        c = v.config
        if c.translator and c.model not in ("random", "fixed"):
            args = dict(kv.split("=", 1) for kv in (c.llm_model_args if c.llm_model else c.model_args).split(","))
            out[v.name] = args["llm"]
    return out


def test_comparison_has_the_baselines_agrivln_and_every_translator_card():
    variants = load_experiment(REPO / "eval/comparison.toml").variants
    models = [v.config.model for v in variants]
    assert models[:2] == ["random", "fixed"]
    assert [v.name for v in variants if not v.config.translator and v.config.model == "hf"] == ["AgriVLN"]
    assert sorted(_llms("eval/comparison.toml").values()) == TRANSLATOR_CARDS
    navigators = {v.config.model_args for v in variants if v.config.model == "hf"}
    assert navigators == {"vlm=qwen2.5-vl-7b-instruct,dtype=bfloat16"}  # one navigator, written once


def test_llm_ablation_has_one_navigator_and_every_translator_card():
    variants = load_experiment(REPO / "eval/ablation_llm.toml").variants
    assert {(v.config.model, v.config.model_args) for v in variants} == \
        {("hf", "vlm=qwen2.5-vl-7b-instruct,dtype=bfloat16")}
    assert sorted(_llms("eval/ablation_llm.toml").values()) == TRANSLATOR_CARDS


def test_principle_ablation_has_table_2s_rows():
    variants = load_experiment(REPO / "eval/ablation_principles.toml").variants
    rows = [("off", None) if not v.config.translator else ("on", tuple(v.config.principle_list))
            for v in variants]
    assert rows == [("off", None)] + [("on", (p,)) for p in PRINCIPLES] + [("on", tuple(PRINCIPLES))]
    assert len({(v.config.model_args, v.config.llm_model_args) for v in variants}) == 1  # the same two models


def _demo_sh_run_config() -> RunConfig:
    """The ``run`` command of scripts/demo.sh's default path, parsed by the real parser (shell parts removed:
    the output folder, the optional MiniLM flags, the pass-through arguments)."""
    text = (REPO / "scripts/demo.sh").read_text()
    m = re.search(r'^python -m taravln_local\.eval run --dataset demo --output_path "\$OUT" --model hf.*?"\$@"$',
                  text, re.M | re.S)
    assert m, "scripts/demo.sh no longer has its hf run command"
    command = m.group(0).replace("\\\n", " ").replace('"$OUT"', "OUT").replace('"$@"', "")
    command = re.sub(r"\$\{MINILM:\+[^}]*\}", "", command)
    ns = build_parser().parse_args(shlex.split(command)[3:])
    return config_from_args(ns, RunConfig)


def test_demo_toml_is_what_demo_sh_runs():
    [variant] = load_experiment(REPO / "eval/demo.toml").variants
    shell = _demo_sh_run_config()
    same = {"dataset_path": "demo", "prompt_hashes": {}}
    assert config_hash(variant.config.to_dict(), same) == config_hash(shell.to_dict(), same)
