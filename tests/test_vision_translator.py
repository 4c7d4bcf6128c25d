"""``--translator_vision first_frame`` (issue 22 item 1): the five-principle translator reads frame 0'0 of its
episode with the instruction, on a VLM -- the navigator's backend's, or ``--llm_model`` when that names one.

Checked where the image leaves us: the hf VLM's inputs (every translate conversation it encodes) and the
scripted OpenAI-compatible server's requests; a text-only ``--llm_model`` is refused before anything is written;
replay reads the ``translator_vision`` key; the config hash changes only with first_frame."""

from __future__ import annotations

import base64
import json

import pytest

from chat_server import ChatServer
from helpers import read_results, run_cli, samples_by_id
from taravln_local.config.run_config import RunConfig
from taravln_local.data.dataset_root import resolve_dataset_root
from taravln_local.data.demo import RESPONSES_FILE
from taravln_local.data.load import load_episode
from taravln_local.config.identity import config_hash
from taravln_local.outputs.layout import FIRST_REQUESTS_NAME
from taravln_local.roles.prompt_set import PromptSet
from taravln_local.stages import VLM_STAGES
from test_resume_after_kill import scripted_models

EPISODES = ["farm_1", "garden_1"]
TINY = ["--model", "hf", "--model_args", "llm=tiny:qwen2,vlm=tiny:qwen2.5-vl,max_pixels=57600",
        "--gen_kwargs", "max_new_tokens=8", "--llm_gen_kwargs", "max_new_tokens=8", "--stl_fallback", "single"]


def demo_root():
    return resolve_dataset_root("demo")


def first_frame(episode_id: str):
    return demo_root() / episode_id / "frames" / "frame_0'0.jpg"


def vision_system() -> str:
    p = PromptSet()
    return p.translator_system(("IR", "ER", "HL", "RR", "RM"), vision=True)


# ------------------------------------------------------------------------------------------ hf
def test_hf_translator_sees_exactly_frame_0_0_of_its_episode_on_the_vlm(tmp_path, monkeypatch):
    pytest.importorskip("transformers")
    from taravln_local.backends.hf.vision import VisionModel

    seen: list[tuple[str, str, list[str]]] = []  # what the VLM encoded: (stage, episode, image paths)
    original = VisionModel._frames_of

    def frames_of(self, conv):
        seen.append((conv.meta["stage"], conv.meta["episode_id"], [str(p.path) for p in conv.images]))
        return original(self, conv)

    monkeypatch.setattr(VisionModel, "_frames_of", frames_of)
    out = tmp_path / "hf"
    run_cli("run", "--dataset", "demo", "--output_path", out, "--episodes", ",".join(EPISODES), "--bertscore", "off",
            "--translator_vision", "first_frame", *TINY)
    translations = [(eid, paths) for stage, eid, paths in seen if stage == "translate"]
    assert sorted(translations) == [(eid, [str(first_frame(eid))]) for eid in EPISODES]
    recs = samples_by_id(out)
    for eid in EPISODES:
        rec = recs[eid]
        assert (rec["translator_frame"], rec["translator_visual_tokens"]) == ("0'0", 66)  # 640x360 at 57600 px
        assert rec["translator_generation"]["visual_tokens"] == [66]
        assert rec["translator_generation"]["prefix_cached_tokens"] > 1000  # the system turn, shared by the batch
    entry = json.loads((out / FIRST_REQUESTS_NAME).read_text(encoding="utf-8"))["stages"]["translate"]
    assert entry["model"] == "tiny:qwen2.5-vl" and entry["visual_tokens"] == [66]
    assert entry["text"].count("<|vision_start|>") == 1 and "Grounding in the first camera frame" in entry["text"]
    results = read_results(out)
    assert results["config"]["translator_vision"] == "first_frame"
    assert "translator/grounding.md" in results["prompt_hashes"]
    assert "translator_vision_system[IR,ER,HL,RR,RM]" in results["prompt_hashes"]
    assert results["backends"]["navigator"]["image_stages"] == {"decide": "vlm", "translate": "vlm"}


def test_hf_llm_model_that_is_a_vlm_translates_with_the_frame(tmp_path, monkeypatch):
    """--llm_model names a VLM (its llm= is image-text-to-text): it translates, the navigator only decides."""
    pytest.importorskip("transformers")
    from taravln_local.backends.hf.vision import VisionModel

    seen = []
    original = VisionModel._frames_of
    monkeypatch.setattr(VisionModel, "_frames_of",
                        lambda self, conv: seen.append((self.src.name, conv.meta["stage"], len(conv.images)))
                        or original(self, conv))
    out = tmp_path / "llm"
    run_cli("run", "--dataset", "demo", "--output_path", out, "--episodes", "farm_1", "--bertscore", "off",
            "--translator_vision", "first_frame", "--model", "hf", "--model_args", "vlm=tiny:qwen3-vl,max_pixels=57600",
            "--llm_model", "hf", "--llm_model_args", "llm=tiny:qwen2.5-vl,max_pixels=57600",
            "--gen_kwargs", "max_new_tokens=4", "--llm_gen_kwargs", "max_new_tokens=4", "--stl_fallback", "single")
    assert ("tiny:qwen2.5-vl", "translate", 1) in seen
    assert not any(stage == "translate" for name, stage, _ in seen if name == "tiny:qwen3-vl")
    assert samples_by_id(out)["farm_1"]["translator_frame"] == "0'0"


# -------------------------------------------------------------------------------------- openai
def test_openai_translate_request_carries_one_image_frame_0_0_to_the_vlm(tmp_path):
    instructions = {eid: load_episode(demo_root(), eid).instruction for eid in EPISODES}
    out = tmp_path / "oa"
    with ChatServer(responder=scripted_models) as server:
        run_cli("run", "--dataset", "demo", "--output_path", out, "--episodes", ",".join(EPISODES),
                "--bertscore", "off", "--translator_vision", "first_frame", "--model", "openai",
                "--model_args", f"base_url={server.base_url},llm=text-llm,vlm=the-vlm,concurrency=2")
        requests = [r.body for r in server.chat_requests]
    translate = [b for b in requests if b["messages"][0]["content"] == vision_system()]
    assert len(translate) == len(EPISODES)
    got = {}
    for body in translate:
        assert body["model"] == "the-vlm"
        parts = body["messages"][1]["content"]
        images = [p for p in parts if p["type"] == "image_url"]
        assert [p["type"] for p in parts] == ["text", "image_url"] and len(images) == 1
        eid = next(e for e, text in instructions.items() if f"<before_instruction> {text} </before_instruction>"
                   == parts[0]["text"])
        url = images[0]["image_url"]["url"]
        assert url.startswith("data:image/jpeg;base64,")
        got[eid] = base64.b64decode(url.split(",", 1)[1])
    assert got == {eid: first_frame(eid).read_bytes() for eid in EPISODES}
    # the subtask lists still go to the text LLM, without an image
    users = [(b, b["messages"][1]["content"]) for b in requests]
    stl = [b for b, user in users if isinstance(user, str) and "<instruction>" in user]
    assert len(stl) == len(EPISODES) and {b["model"] for b in stl} == {"text-llm"}
    recs = samples_by_id(out)
    assert all((recs[e]["translator_frame"], recs[e]["translator_visual_tokens"]) == ("0'0", None) for e in EPISODES)
    assert recs["farm_1"]["after_instruction"] == "Walk to the barrel and stop."


# ------------------------------------------------------------------------------------ refusals
@pytest.mark.parametrize("extra,says", [
    (["--llm_model", "hf", "--llm_model_args", "llm=tiny:qwen2"], "--llm_model hf (llm=tiny:qwen2) names no VLM"),
    (["--llm_model", "openai", "--llm_model_args", "llm=Qwen/Qwen2.5-7B-Instruct"], "names no VLM"),
])
def test_a_text_only_llm_model_is_refused_with_one_line_writing_nothing(tmp_path, extra, says):
    out = tmp_path / "never"
    res = run_cli("run", "--dataset", "demo", "--output_path", out, "--translator_vision", "first_frame",
                  "--model", "hf", "--model_args", "vlm=tiny:qwen2.5-vl", *extra, expect=2)
    lines = [line for line in res.err.splitlines() if line.strip()]
    assert len(lines) == 1 and says in lines[0] and "--translator_vision first_frame" in lines[0], res.err
    assert not out.exists()


@pytest.mark.parametrize("extra,says", [
    (["--model", "random"], "action policy"),
    (["--model", "replay", "--model_args", "responses=x.json", "--translator", "off"], "needs the translator"),
])
def test_first_frame_without_a_translator_is_refused(tmp_path, extra, says):
    out = tmp_path / "never"
    res = run_cli("run", "--dataset", "demo", "--output_path", out, "--translator_vision", "first_frame", *extra,
                  expect=2)
    assert says in res.err and len([line for line in res.err.splitlines() if line.strip()]) == 1
    assert not out.exists()


@pytest.mark.parametrize("method", ["imac", "agrivln"])
def test_first_frame_with_a_method_that_runs_no_translator_names_the_method(tmp_path, method):
    """Issue 29: was "it is off (--translator off)", a flag the user did not give."""
    out = tmp_path / "never"
    res = run_cli("run", "--dataset", "demo", "--output_path", out, "--translator_vision", "first_frame",
                  "--method", method, "--model", "replay", "--model_args", "responses=x.json", expect=2)
    lines = [line for line in res.err.splitlines() if line.strip()]
    assert lines == [f"error: --translator_vision first_frame needs the translator; it is off (--method {method} "
                     "runs no translator)"]
    assert not out.exists()


def test_a_vlm_named_by_llm_model_is_accepted_before_loading():
    from taravln_local.runner.backend_pair import backend_requests, refuse_blind_translator

    for args in ("llm=tiny:qwen2.5-vl", "llm=qwen2.5-vl-7b-instruct", "llm=tiny:qwen2,vlm=tiny:qwen2.5-vl"):
        cfg = RunConfig(dataset="demo", output_path="o", model="hf", model_args="vlm=tiny:qwen2.5-vl",
                        llm_model="hf", llm_model_args=args, translator_vision="first_frame")
        refuse_blind_translator(cfg)
        nav, llm = backend_requests(cfg)
        # the stages that always see a frame (decide; IMAC's repair and check), and here the translator too
        assert nav.vision_stages == VLM_STAGES and llm.vision_stages == VLM_STAGES | {"translate"}
    plain = RunConfig(dataset="demo", output_path="o", model="hf", model_args="llm=a,vlm=b")
    assert backend_requests(plain)[0].vision_stages == VLM_STAGES


# --------------------------------------------------------------------------------------- replay
def _responses_with_vision(tmp_path, drop: str | None = None):
    data = json.loads((demo_root() / RESPONSES_FILE).read_text(encoding="utf-8"))
    for eid, entry in data.items():
        entry["translator_vision"] = (f"<thought>the image shows it</thought>"
                                      f"<after_instruction>Seen translation of {eid}.</after_instruction>")
    if drop:
        del data[drop]["translator_vision"]
    path = tmp_path / "responses.json"
    path.write_text(json.dumps(data), encoding="utf-8")
    return path


def test_replay_reads_translator_vision_for_a_translation_that_sees(tmp_path):
    responses = _responses_with_vision(tmp_path, drop="garden_1")
    common = ["--dataset", "demo", "--episodes", ",".join(EPISODES), "--bertscore", "off", "--model", "replay",
              "--model_args", f"responses={responses}"]
    run_cli("run", *common, "--output_path", tmp_path / "seen", "--translator_vision", "first_frame")
    run_cli("run", *common, "--output_path", tmp_path / "text")
    seen, text = samples_by_id(tmp_path / "seen"), samples_by_id(tmp_path / "text")
    assert seen["farm_1"]["after_instruction"] == "Seen translation of farm_1."
    assert seen["farm_1"]["translator_frame"] == "0'0" and seen["farm_1"]["translator_visual_tokens"] is None
    # garden_1 has no translator_vision answer: an error for that episode only, at the translate stage
    assert seen["garden_1"]["status"] == "aborted" and seen["garden_1"]["abort_stage"] == "translate"
    assert "'translator_vision'" in seen["garden_1"]["abort_reason"]
    # the text translator reads the translator key, as before, and its records carry no vision fields
    assert text["farm_1"]["after_instruction"] != "Seen translation of farm_1." and text["farm_1"]["status"] == "ok"
    assert "translator_frame" not in text["farm_1"] and "translator_visual_tokens" not in text["farm_1"]


def test_a_first_frame_that_cannot_be_sent_fails_its_episode_at_translate():
    """Frame 0'0 is checked like a navigator's frame before the batch goes out (load checks it too; this is
    the check at send time): the episode fails at translate, the others are translated."""
    from types import SimpleNamespace

    from taravln_local.backends.base import Generation
    from taravln_local.errors import EpisodeAborted
    from taravln_local.roles.translator import Translator
    from taravln_local.runner.language_stages import Preparation, translate

    def check(path):
        if path.parent.parent.name == "farm_1":
            raise EpisodeAborted(f"{path.name}: not a regular file")

    stages = SimpleNamespace(translator=Translator(PromptSet(), ["RM"], vision=True), check_frame=check,
                             bertscorer=None)
    preps = [Preparation.start(load_episode(demo_root(), eid)) for eid in EPISODES]
    sent = []

    def run_batch(stage, convs):
        sent.extend((stage, c.meta["episode_id"], [p.path for p in c.images]) for c in convs)
        answer = "<thought>t</thought><after_instruction>Go.</after_instruction>"
        return [Generation(answer, extra={"visual_tokens": [7]}) for _ in convs]

    live, failures = translate(stages, preps, run_batch)
    assert sent == [("translate", "garden_1", [first_frame("garden_1")])]
    assert [p.episode.episode_id for p in live] == ["garden_1"]
    assert (live[0].record.translator_frame, live[0].record.translator_visual_tokens) == ("0'0", 7)
    [failure] = failures
    assert failure.stage == "translate" and failure.prep.episode.episode_id == "farm_1"
    assert failure.error.reason == "translator: frame_0'0.jpg: not a regular file"


def test_a_broken_first_frame_names_its_episode_once_in_the_abort_reason(tmp_path):
    """Issue 29: the reason was ``farm_1: translator: farm_1: frames/frame_0'0.jpg: ...``; the frame check's own
    reason starts with the episode id, and the stage's ``translator:`` goes after it, as in every other reason."""
    import shutil
    from functools import partial
    from types import SimpleNamespace

    from taravln_local.data.validate import check_frame_readable
    from taravln_local.roles.translator import Translator
    from taravln_local.runner.language_stages import Preparation, translate

    shutil.copytree(demo_root() / "farm_1", tmp_path / "farm_1")
    (tmp_path / "farm_1" / "frames" / "frame_0'0.jpg").write_bytes(b"garbage")
    stages = SimpleNamespace(translator=Translator(PromptSet(), ["RM"], vision=True), bertscorer=None,
                             check_frame=partial(check_frame_readable, root=tmp_path))
    live, [failure] = translate(stages, [Preparation.start(load_episode(tmp_path, "farm_1"))], lambda s, c: [])
    assert live == []
    failure.prep.record.abort(failure.error, failure.stage)
    assert failure.prep.record.abort_reason == ("farm_1: translator: frames/frame_0'0.jpg: unreadable image "
                                                "(not a JPEG or PNG image)")


# ----------------------------------------------------------------------------------------- hash
def test_the_hash_changes_only_with_first_frame():
    prompts = PromptSet()

    def hashed(**kw):
        cfg = RunConfig(dataset="demo", output_path="o", model="replay", model_args="responses=r.json", **kw)
        vision = cfg.translator_vision == "first_frame"
        return cfg.to_dict(), config_hash(cfg.to_dict(), {"prompt_hashes": prompts.hashes(cfg.principle_list,
                                                                                           vision=vision)})

    (default, h0), (off, h_off), (seen, h_seen) = hashed(), hashed(translator_vision="off"), \
        hashed(translator_vision="first_frame")
    assert default == off and h0 == h_off and "translator_vision" not in default
    assert seen["translator_vision"] == "first_frame" and h_seen != h0
    assert list(seen) == [*list(default)[:list(default).index("principles") + 1], "translator_vision",
                          *list(default)[list(default).index("principles") + 1:]]
    # the grounding file alone changes it too: the seeing translator's hash covers its prompt
    assert config_hash(seen, {"prompt_hashes": prompts.hashes(vision=True)}) != \
        config_hash(seen, {"prompt_hashes": prompts.hashes()})


def test_report_names_the_seeing_translator_by_its_vlm():
    from taravln_local.outputs.results import ResultsConfig
    from taravln_local.report import names

    hf = dict(model="hf", model_args="llm=qwen2.5-7b-instruct,vlm=qwen2.5-vl-7b-instruct")
    assert names.method_name(ResultsConfig(**hf)) == "T-araVLN (Qwen2.5-7B-Instruct)"
    seen = ResultsConfig(**hf, translator_vision="first_frame")
    assert names.method_name(seen) == "T-araVLN + first frame (Qwen2.5-VL-7B-Instruct)"
    assert names.translator_llm(ResultsConfig(model="hf", model_args="vlm=v", llm_model="hf",
                                              llm_model_args="llm=tiny:qwen2.5-vl", translator_vision="first_frame",
                                              principles="RM")) == "tiny:qwen2.5-vl"
    assert names.method_name(ResultsConfig(model="openai", model_args="model=m", translator_vision="first_frame",
                                           principles="RM")) == "T-araVLN[RM] + first frame (m)"


def test_a_sweep_builds_one_backend_seeing_for_every_variant_that_needs_it(monkeypatch):
    """A text and a seeing translator over one backend: built once, for the union of the stages that carry an
    image (routing is per conversation, so the text variant's translations still go to its LLM)."""
    from taravln_local.sweep import models

    made = []
    monkeypatch.setattr(models, "create_requested", lambda request: made.append(request) or _Stub())
    base = dict(dataset="demo", output_path="o", model="hf", model_args="llm=tiny:qwen2,vlm=tiny:qwen2.5-vl")
    pool = models.ModelPool([RunConfig(**base), RunConfig(**base, translator_vision="first_frame")])
    first = pool.backends_for(RunConfig(**base))
    second = pool.backends_for(RunConfig(**base, translator_vision="first_frame"))
    assert first.navigator is second.navigator and len(made) == 1
    assert made[0].stages == frozenset({"translate", "stl", "decide"})
    assert made[0].vision_stages == VLM_STAGES | {"translate"}


class _Stub:
    name, needs_language = "stub", True

    def chat(self, conversations, generation):
        return []

    def describe(self):
        return {}

    def close(self):
        pass
