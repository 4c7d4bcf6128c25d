"""``sweep``: every variant of an experiment file in one process, each model loaded once, answers that variants
share computed once, a finished sweep run again asks no model anything, a failing variant does not stop the rest.

Model loads and model calls are counted by spying on the real functions (``hf.backend._load``, the backends' ``chat``,
the registry's ``create`` functions): each spy records the call and runs the real code.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import fields
from pathlib import Path

import pytest

from helpers import read_results, read_samples
from taravln_local.backends import baselines, replay
from taravln_local.config.run_config import RunConfig
from taravln_local.data.dataset_root import resolve_dataset_root
from taravln_local.data.demo import RESPONSES_FILE
from taravln_local.eval.cli import main
from taravln_local.commands.run_command import run_evaluation
from taravln_local.report import inputs as report_inputs

EPISODES = "farm_1,farm_2,garden_1"
RUN_FIELDS = {f.name for f in fields(RunConfig)}


def spy(monkeypatch, owner, name: str) -> list:
    """Record every call of ``owner.name`` (its arguments) and run the real one."""
    calls: list = []
    real = getattr(owner, name)

    def recording(*args, **kwargs):
        calls.append(args)
        return real(*args, **kwargs)

    monkeypatch.setattr(owner, name, recording)
    return calls


def stage_counts(chat_calls: list) -> Counter:
    """Conversations that reached a backend's chat(), by stage (args are (self, conversations, generation))."""
    return Counter(c.meta["stage"] for call in chat_calls for c in call[1])


def write(path: Path, text: str) -> Path:
    path.write_text(text, encoding="utf-8")
    return path


@pytest.fixture()
def responses() -> Path:
    return resolve_dataset_root("demo") / RESPONSES_FILE


def baseline_experiment(tmp_path: Path, responses: Path) -> Path:
    """Random, Fixed and three oracle-replay rows; two of them send the same translate/stl conversations."""
    return write(tmp_path / "exp.toml", f"""
dataset = "demo"
output_path = "{tmp_path / 'out'}"
episodes = "{EPISODES}"

[[variant]]
name = "Random"
model = "random"

[[variant]]
name = "Fixed"
model = "fixed"

[[variant]]
name = "Oracle"
model = "replay"
model_args = "responses={responses}"
bertscore = "off"

[[variant]]  # same conversations as Oracle: only the evaluation start differs
name = "Oracle (AgriVLN start)"
model = "replay"
model_args = "responses={responses}"
protocol_variant = "agrivln"
bertscore = "off"

[[variant]]  # the subtask list is built from the original instruction: other stl conversations
name = "Oracle, no translator"
model = "replay"
model_args = "responses={responses}"
translator = "off"
""")


def test_a_sweep_shares_backends_and_answers_and_a_second_sweep_asks_nothing(tmp_path, responses, monkeypatch,
                                                                              capsys):
    exp = baseline_experiment(tmp_path, responses)
    out = tmp_path / "out"
    creates = {n: spy(monkeypatch, m, f) for n, m, f in
               (("replay", replay, "create"), ("random", baselines, "create_random"),
                ("fixed", baselines, "create_fixed"))}
    replay_chat = spy(monkeypatch, replay.ReplayBackend, "chat")
    policy_chat = spy(monkeypatch, baselines._Policy, "chat")

    assert main(["sweep", "--config", str(exp)]) == 0
    slugs = ["random", "fixed", "oracle", "oracle-agrivln-start", "oracle-no-translator"]
    assert sorted(p.name for p in out.iterdir()) == sorted(slugs + ["report"])
    # one backend per distinct (name, model_args): the three replay rows share one
    assert {n: len(c) for n, c in creates.items()} == {"replay": 1, "random": 1, "fixed": 1}
    # 3 translations (Oracle; the AgriVLN-start row reuses them), 3 + 3 subtask lists (Oracle; no translator)
    assert stage_counts(replay_chat) == {"translate": 3, "stl": 6, "decide": stage_counts(replay_chat)["decide"]}
    results = {s: read_results(out / s) for s in slugs}
    assert results["oracle"]["config"]["label"] == "Oracle"
    assert results["oracle-agrivln-start"]["config"]["label"] == "Oracle (AgriVLN start)"
    # reused answers are marked and never counted as model calls
    reused = results["oracle-agrivln-start"]["profile"]
    assert (reused["translate"]["calls"], reused["translate"]["cached_calls"]) == (0, 3)
    assert (reused["stl"]["calls"], reused["stl"]["cached_calls"], reused["stl"]["batches"]) == (0, 3, 0)
    assert reused["translate"]["latency_s"]["p50"] is None  # no 0-second "calls" in the latency figures
    first = results["oracle"]["profile"]
    assert (first["translate"]["calls"], first["translate"]["cached_calls"]) == (3, 0)
    recs = read_samples(out / "oracle-agrivln-start")
    assert all(r["translator_generation"]["cached"] is True and r["stl_generation"]["cached"] is True
               for r in recs)
    assert not any("cached" in r["translator_generation"] for r in read_samples(out / "oracle"))
    assert "answers reused from earlier variants of this sweep" in capsys.readouterr().out
    # a reused answer gives the same results as a plain run of that row
    row = {k: v for k, v in results["oracle-agrivln-start"]["config"].items() if k in RUN_FIELDS}
    alone = run_evaluation(RunConfig(**{**row, "output_path": str(tmp_path / "alone")}))
    assert alone.groups_json() == results["oracle-agrivln-start"]["results"]
    def what(rec):  # what the episode did, without timings and the cached mark
        return (rec["after_instruction"], rec["subtask_list"], [(s["time"], s["action"], s["state"], s["judge"])
                                                                  for s in rec["steps"]])
    assert [what(r) for r in read_samples(tmp_path / "alone")] == [what(r) for r in recs]

    # the same sweep again: every variant is finished, nothing is built, no model is asked, results are kept
    before = {s: (out / s / "results.json").read_bytes() for s in slugs}
    for calls in (*creates.values(), replay_chat, policy_chat):
        calls.clear()
    capsys.readouterr()
    reads = spy(monkeypatch, report_inputs, "read_input")
    assert main(["sweep", "--config", str(exp)]) == 0
    assert sorted(Path(a[0]).name for a in reads) == sorted(slugs)  # each folder read once for all reports
    assert not any(creates.values()) and replay_chat == [] and policy_chat == []
    assert {s: (out / s / "results.json").read_bytes() for s in slugs} == before
    printed = capsys.readouterr()
    assert printed.out.count("finished earlier") == len(slugs)
    # the AgriVLN-start row is under another protocol variant: the report refuses to mix them in one table,
    # so the sweep writes one report per (protocol, variant, dataset)
    reports = sorted(p.name for p in (out / "report").iterdir())
    assert reports == ["faithful-agrivln", "faithful-tara"]
    assert all((out / "report" / r / "index.html").is_file() for r in reports)
    assert printed.out.count("report: ") == 2


def test_more_episodes_resume_only_the_new_ones_and_the_command_line_applies_to_every_variant(
        tmp_path, responses, monkeypatch):
    exp = baseline_experiment(tmp_path, responses)
    out = tmp_path / "out"
    assert main(["sweep", "--config", str(exp), "--variants", "random,Oracle", "--episodes", "farm_1",
                 "--report", "off"]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["oracle", "random"]
    assert [r["episode_id"] for r in read_samples(out / "random")] == ["farm_1"]
    replay_chat = spy(monkeypatch, replay.ReplayBackend, "chat")
    assert main(["sweep", "--config", str(exp), "--variants", "oracle", "--episodes", "farm_1,farm_2",
                 "--report", "off"]) == 0
    # the finished episode is not asked again: one translation, one subtask list, farm_2's decisions
    assert {c.meta["episode_id"] for call in replay_chat for c in call[1]} == {"farm_2"}
    assert read_results(out / "oracle")["n-samples"]["selected"] == 2


def test_a_variant_that_cannot_run_is_one_line_and_the_others_run(tmp_path, responses, monkeypatch, capsys):
    missing = tmp_path / "missing.json"
    exp = write(tmp_path / "exp.toml", f"""
dataset = "demo"
output_path = "{tmp_path / 'out'}"
episodes = "farm_1"
[[variant]]
name = "Broken"
model = "replay"
model_args = "responses={missing}"
[[variant]]
name = "Random"
model = "random"
[[variant]]
name = "Broken too"
model = "replay"
model_args = "responses={missing}"
protocol = "corrected"
""")
    creates = spy(monkeypatch, replay, "create")
    assert main(["sweep", "--config", str(exp), "--report", "off"]) == 2
    err = [l for l in capsys.readouterr().err.splitlines() if l.startswith("error: ")]
    assert len(err) == 3
    assert err[0].startswith("error: variant 'Broken': replay: responses file not found")
    assert err[1].startswith("error: variant 'Broken too': replay: responses file not found")
    assert err[2].startswith("error: 2 of 3 variants could not run (broken, broken-too)")
    assert len(creates) == 1  # a backend that failed to build is not tried again
    assert [r["status"] for r in read_samples(tmp_path / "out" / "random")] == ["ok"]
    assert not (tmp_path / "out" / "broken" / "run_config.json").exists()  # as run: the folder is not claimed


@pytest.mark.parametrize("body, expected", [
    ('model = "random"\n', "an experiment needs one [[variant]] table per row"),
    ('[run]\nmodel = "random"\n', "is a single run's config"),
    ('[[variant]]\nname = "A"\nmodel = "random"\nmodle_args = "x"\n', "variant 'A': unknown keys ['modle_args']"),
    ('[[variant]]\nname = "A"\nmodel = "random"\noutput_path = "x"\n', "variant 'A': 'output_path' cannot be set"),
    ('[[variant]]\nname = "A b"\nmodel = "random"\n[[variant]]\nname = "a-B"\nmodel = "fixed"\n',
     "its folder 'a-b' is also variant 'A b''s"),
    ('[[variant]]\nmodel = "random"\n', "variant 1 needs a name"),
    ('[[variant]]\nname = "Report"\nmodel = "random"\n', "where the sweep writes its report"),
    ('[[variant]]\nname = "A"\nmodel = "random"\nbatch_size = 0\n', "variant 'A': --batch_size must be >= 1"),
    ('[[variant]]\nname = "A"\nmodel = "random"\nmodel_args = "seed"\n',
     "variant 'A': --model_args: model_args item 'seed' is not key=value"),
    ('[[variant]]\nname = "A"\nmodel = "random"\n[[variant]]\nname = "B"\nmodel = "gpt"\n',
     "variant 'B': --model must be one of"),
])
def test_a_bad_experiment_file_is_one_line_exit_2_and_nothing_runs(tmp_path, capsys, body, expected):
    exp = write(tmp_path / "exp.toml", f'dataset = "demo"\noutput_path = "{tmp_path / "out"}"\n{body}')
    assert main(["sweep", "--config", str(exp)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and expected in err[0], err
    assert not (tmp_path / "out").exists()


def test_an_experiment_file_that_is_not_a_table_is_one_line(tmp_path, capsys):
    exp = write(tmp_path / "exp.json", '[{"name": "A", "model": "random"}]')
    assert main(["sweep", "--config", str(exp), "--output_path", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "the top level must be a table of options (an object in JSON); got list" in err[0], err
    assert not (tmp_path / "out").exists()


def test_unknown_variants_and_missing_output_path_are_usage_errors(tmp_path, capsys):
    exp = write(tmp_path / "exp.toml", 'dataset = "demo"\n[[variant]]\nname = "A"\nmodel = "random"\n')
    assert main(["sweep", "--config", str(exp)]) == 2
    assert "--output_path is required" in capsys.readouterr().err
    assert main(["sweep", "--config", str(exp), "--output_path", str(tmp_path / "o"), "--variants", "b"]) == 2
    assert "no variant named 'b'; the variants are a" in capsys.readouterr().err


# ------------------------------------------------------------------------------------ real tiny models
def test_hf_sweep_loads_each_model_once_and_computes_shared_translations_once(tmp_path, monkeypatch):
    """demo.toml's shape on tiny random models: one hf backend (LLM + VLM) for three rows."""
    pytest.importorskip("transformers")
    from taravln_local import bertscore
    from taravln_local.backends.hf import backend as hf_backend

    use_minilm = bertscore.minilm_path() is not None
    exp = write(tmp_path / "exp.toml", f"""
dataset = "demo"
output_path = "{tmp_path / 'out'}"
episodes = "farm_1"
protocol = "faithful"
stl_fallback = "single"
batch_size = 1
max_new_tokens = 4
llm_max_new_tokens = 8
offline = true
model = "hf"
model_args = "llm=tiny:qwen2,vlm=tiny:qwen2.5-vl,max_pixels=12544"
{f'bertscore_model = "{bertscore.minilm_path()}"' if use_minilm else 'bertscore = "off"'}
{'bertscore_layers = 6' if use_minilm else ''}

[[variant]]
name = "T-araVLN"

[[variant]]  # the same translations and subtask lists as T-araVLN
name = "T-araVLN, AgriVLN start"
protocol_variant = "agrivln"

[[variant]]  # the same backend, no translations
name = "AgriVLN"
translator = "off"
""")
    loads = spy(monkeypatch, hf_backend, "_load")
    chats = spy(monkeypatch, hf_backend.HFBackend, "chat")
    scorers = spy(monkeypatch, bertscore, "load_bertscorer")
    assert main(["sweep", "--config", str(exp), "--report", "off"]) == 0
    assert sorted(call[0].name for call in loads) == ["tiny:qwen2", "tiny:qwen2.5-vl"]  # each model once
    sent = stage_counts(chats)
    assert (sent["translate"], sent["stl"]) == (1, 2)  # T-araVLN: 1 + 1; AgriVLN: its own subtask list
    assert len(scorers) == (1 if use_minilm else 0)  # one encoder for both rows with a translator
    out = tmp_path / "out"
    # every row navigates itself: one decision where the tiny VLM's answer without <state> crashes the
    # T-araVLN loop; the AgriVLN-2026 revision keeps the states on a missing <state> and goes on
    calls = {slug: read_samples(out / slug)[0]
             for slug in ("t-aravln", "t-aravln-agrivln-start", "agrivln")}
    assert [calls[s]["n_decision_calls"] for s in ("t-aravln", "agrivln")] == [1, 1]
    assert calls["t-aravln-agrivln-start"]["n_decision_calls"] > 1
    assert all(st["state"] is None for st in calls["t-aravln-agrivln-start"]["steps"])
    assert sent["decide"] == sum(c["n_decision_calls"] for c in calls.values())
    shared = read_results(out / "t-aravln-agrivln-start")
    assert shared["profile"]["translate"]["cached_calls"] == 1 and shared["profile"]["translate"]["calls"] == 0
    assert shared["backends"]["navigator"]["stages"] == {"translate": "llm", "stl": "llm", "decide": "vlm"}

    loads.clear(), chats.clear()
    assert main(["sweep", "--config", str(exp), "--report", "off"]) == 0
    assert loads == [] and chats == []  # finished: nothing loaded, no model asked


def test_a_batch_with_reused_answers_counts_only_the_model_answers():
    from taravln_local.backends.answer_cache import reused
    from taravln_local.backends.base import Generation
    from taravln_local.profiling import Profiler

    prof = Profiler()
    with prof.batch("translate") as rec:
        rec.add([Generation("asked", prompt_tokens=10, completion_tokens=5),
                 reused(Generation("reused", prompt_tokens=10, completion_tokens=5, latency_s=1.5))])
    with prof.batch("stl") as rec:
        rec.add([reused(Generation("reused", prompt_tokens=7, completion_tokens=3))])
    summary = prof.summary()
    tr, stl = summary["translate"], summary["stl"]
    assert (tr["calls"], tr["cached_calls"], tr["batches"], tr["prompt_tokens"], tr["completion_tokens"]) == \
        (1, 1, 1, 10, 5)
    assert tr["amortized_per_call_s"] == tr["batch_seconds"]  # the batch wall is the one asked answer's
    assert (stl["calls"], stl["cached_calls"], stl["batches"], stl["batch_seconds"], stl["prompt_tokens"]) == \
        (0, 1, 0, 0, 0)
    assert stl["latency_s"]["p50"] is None and stl["tokens_per_s"] is None


def test_a_backend_is_closed_once_after_the_last_variant_that_uses_it(tmp_path, responses, monkeypatch):
    exp = write(tmp_path / "exp.toml", f"""
dataset = "demo"
output_path = "{tmp_path / 'out'}"
episodes = "farm_1"
[[variant]]
name = "Oracle"
model = "replay"
model_args = "responses={responses}"
bertscore = "off"
[[variant]]
name = "Oracle again"
model = "replay"
model_args = "responses={responses}"
protocol = "corrected"
bertscore = "off"
[[variant]]
name = "Random"
model = "random"
""")
    events: list[str] = []
    for owner, name, event in ((replay.ReplayBackend, "close", "close replay"),
                               (replay.ReplayBackend, "chat", "replay"), (baselines._Policy, "chat", "random")):
        real = getattr(owner, name)
        monkeypatch.setattr(owner, name, lambda *a, _real=real, _event=event, **k: (events.append(_event),
                                                                                    _real(*a, **k))[1])
    assert main(["sweep", "--config", str(exp), "--report", "off"]) == 0
    assert events.count("close replay") == 1  # shared by two variants, closed once
    last_replay = max(i for i, e in enumerate(events) if e == "replay")
    assert last_replay < events.index("close replay") < events.index("random")  # freed before the next model


def test_one_model_named_in_two_backends_is_warned_about(caplog):
    from taravln_local.sweep.models import ModelPool

    rows = [RunConfig(dataset="demo", output_path="a", model="hf", model_args="llm=L,vlm=V"),
            RunConfig(dataset="demo", output_path="b", model="hf", model_args="vlm=V", llm_model="hf",
                      llm_model_args="llm=X")]
    with caplog.at_level("WARNING", logger="taravln_local"):
        ModelPool(rows)
    assert "hf model V is loaded by 2 different backends" in caplog.text
    caplog.clear()
    with caplog.at_level("WARNING", logger="taravln_local"):
        ModelPool([RunConfig(dataset="demo", output_path="a", model="hf", model_args="llm=V,vlm=V")])
    assert caplog.text == ""  # one backend loads a model named for both roles once
