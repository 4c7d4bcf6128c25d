"""``report`` captions name each run's sampling settings (issue 20 item 1, "named in report captions"):
``decoding: greedy`` once when every row decoded alike, else each row's values by name."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from taravln_local.config.run_config import RunConfig
from taravln_local.data.dataset_root import resolve_dataset_root
from taravln_local.data.demo import RESPONSES_FILE
from taravln_local.commands.run_command import run_evaluation
from taravln_local.report.build import build_report
from taravln_local.report.sampling_text import role_text

EPISODES = "farm_1,garden_1"


def replay_run(out: Path, label: str, **settings) -> Path:
    responses = resolve_dataset_root("demo") / RESPONSES_FILE
    run_evaluation(RunConfig(dataset="demo", output_path=str(out), model="replay", label=label,
                             model_args=f"responses={responses}", episodes=EPISODES, bertscore=False, **settings))
    return out


def captions(report: Path) -> dict[str, str]:
    return {name: (report / f"{name}.md").read_text(encoding="utf-8")
            for name in ("table_comparison", "table_paired", "per_scene")}


def test_captions_name_each_runs_sampling_where_they_differ(tmp_path):
    greedy = replay_run(tmp_path / "greedy", "Greedy")
    sampled = replay_run(tmp_path / "sampled", "Sampled", gen_kwargs="temperature=0.7,top_p=0.8,seed=3",
                         llm_gen_kwargs="preset=authors", seed=5)
    assert json.loads((sampled / "results.json").read_text())["config"]["temperature"] == 0.7
    texts = captions(build_report([greedy, sampled], tmp_path / "report").parent)
    expected = ("decoding: Greedy: greedy; Sampled: navigator temperature 0.7, top_p 0.8, seed 3, translator and "
                "subtask list temperature 1, top_p 1, top_k 0, repetition_penalty 1, seed 5")
    for name, text in texts.items():
        assert expected in text, name


def test_runs_that_decoded_alike_get_one_phrase(tmp_path):
    a = replay_run(tmp_path / "a", "A")
    b = replay_run(tmp_path / "b", "B", principles="IR")
    text = captions(build_report([a, b], tmp_path / "report").parent)["table_comparison"]
    assert "decoding: greedy;" in text and "A: greedy" not in text


@pytest.mark.parametrize("config, prefix, expected", [
    ({}, "", "greedy"),
    ({"temperature": 0.0, "seed": 2}, "", "greedy"),
    ({"temperature": 0.6, "top_k": 20, "seed": 2}, "", "temperature 0.6, top_k 20, seed 2"),
    ({"llm_temperature": 0.6, "llm_sampling_seed": 9, "seed": 2}, "llm_", "temperature 0.6, seed 9"),
])
def test_role_text(config, prefix, expected):
    assert role_text(config, prefix) == expected
