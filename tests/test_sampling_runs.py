"""Reproducible sampling end to end (issue 20, item 2): a sampled tiny-model ``hf`` run gives the same records
whatever the batch size, after a resume, and under two data-parallel ranks; another seed gives other answers.

The runs sample the translator and the subtask list with a tiny ``hf`` model and navigate with the seeded
Random policy, which keeps each run to seconds on two cores; the navigator's sampling (a tiny VLM, a frame per
row) is checked the same way at the backend, in tests/test_sampling.py.

Why it holds: each request samples with its own generator, seeded from (seed, episode, stage, step)
(``sample_seeds.py``, ``backends/hf/sampling.py``), never from ``generate``'s global RNG, which the rows of a
batch share.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from test_data_parallel import ENV, _by_id, _torchrun
from taravln_local.config.run_config import RunConfig
from taravln_local.commands.run_command import run_evaluation

pytest.importorskip("transformers")

EPISODES = "farm_1,greenhouse_2,forest_1,village_2"
MODELS = {"model": "random", "llm_model": "hf", "llm_model_args": "llm=tiny:qwen2"}
SAMPLED = "temperature=0.7,seed=3"
#: differs with the batch an answer came in, not with the answer: how much of the prompt a cache held
BATCH_FACTS = ("prefix_cached_tokens",)


def _run(out, episodes=EPISODES, gen="", llm_gen=SAMPLED, **kw):
    cfg = RunConfig(dataset="demo", output_path=str(out), **MODELS, bertscore="off", protocol="corrected",
                    stl_fallback="single", episodes=episodes, offline=True, gen_kwargs=gen,
                    llm_gen_kwargs=f"max_new_tokens=24,{llm_gen}", **kw)
    return run_evaluation(cfg)


def _answers(out) -> dict[str, dict]:
    """Each episode's record, timings and batch-only facts aside."""
    records = _by_id(out)
    for r in records.values():
        for g in [r.get("translator_generation") or {}, r.get("stl_generation") or {},
                  *(s["generation"] for s in r["steps"])]:
            for key in BATCH_FACTS:
                g.pop(key, None)
    return records


def test_a_sampled_answer_depends_on_the_seed_and_the_request_only(tmp_path):
    one, eight, resumed = tmp_path / "bs1", tmp_path / "bs8", tmp_path / "resumed"
    _run(one, batch_size=1)
    _run(eight, batch_size=8)
    by_one = _answers(one)
    assert len(by_one) == 4
    seeds = [r[f"{stage}_generation"]["sample_seed"] for r in by_one.values() for stage in ("translator", "stl")]
    assert len(set(seeds)) == 8 and all(isinstance(s, int) for s in seeds)  # recorded per request
    assert _answers(eight) == by_one  # batch size and batch composition change nothing

    # killed after two episodes (what a kill leaves: those records), then the same command again
    _run(resumed, episodes="greenhouse_2,village_2", batch_size=8)
    _run(resumed, batch_size=3)
    assert _answers(resumed) == by_one

    other = tmp_path / "seed4"
    _run(other, batch_size=8, llm_gen="temperature=0.7,seed=4")
    answers = {e: (r["translator_raw"], r["stl_raw"]) for e, r in by_one.items()}
    assert {e: (r["translator_raw"], r["stl_raw"]) for e, r in _answers(other).items()} != answers


def test_greedy_records_carry_no_sampling_facts(tmp_path):
    _run(tmp_path / "g", episodes="farm_1", llm_gen="", batch_size=1)
    [record] = _answers(tmp_path / "g").values()
    assert "sample_seed" not in record["translator_generation"] and "sample_seed" not in record["stl_generation"]
    written = json.loads((tmp_path / "g" / "results.json").read_text())["config"]
    assert not {"temperature", "sampling_seed", "llm_temperature"} & set(written)


@pytest.mark.slow
def test_two_ranks_sample_what_one_process_samples(tmp_path):
    one, two = tmp_path / "one", tmp_path / "two"
    args = ["run", "--dataset", "demo", *(f"--{k}={v}" for k, v in MODELS.items()), "--protocol", "corrected",
            "--stl_fallback", "single", "--bertscore", "off", "--episodes", EPISODES,
            "--llm_gen_kwargs", f"max_new_tokens=24,{SAMPLED}"]
    plain = subprocess.run([sys.executable, "-m", "taravln_local.eval", *args, "--output_path", str(one)], env=ENV,
                           capture_output=True, text=True, timeout=180)
    assert plain.returncode == 0, plain.stderr[-2000:]
    ranked = subprocess.run(_torchrun(*args, "--output_path", str(two)), env=ENV, capture_output=True, text=True,
                            timeout=180)
    assert ranked.returncode == 0, ranked.stderr[-3000:]
    assert _answers(two) == _answers(one)
