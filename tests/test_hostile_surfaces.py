"""Issue 19's defects outside the redesign: server facts, nested bodies, ``prepare`` bounds, labels lines,
sampling keys in ``extra_body``, and numbers nobody checked (items 3, 4, 5, 12, 15, 16).

Each test reproduces what the code before the fix did with one hostile input, and asserts on counts and
shapes (bytes stored, frames written, problem lines), never on timings:

- a 3 MB ``finish_reason`` was stored in every step; one nested 600 deep was an internal error (item 3, 4);
- a clip whose last frame has pts 3600 s made ``prepare`` write 18,001 frames; a 6000x6000 JPEG named
  ``.mp4`` was decoded whole (469 MB) before anything refused it; a 255:1 sample aspect ratio was widened to
  a 16,320 px picture and resized twice (item 5);
- one labels line of 100,000 ``[``, a ``"\\ud800"`` instruction or a 300-digit id stopped the whole
  ``prepare`` (item 12);
- ``extra_body={"temperature": 0.7}`` overrode the greedy body the answer cache believed in (item 15);
- ``usage.prompt_tokens = 1e30`` reached the profile, ``length: 1e308`` made NE 5.6e307 (item 16).
"""

from __future__ import annotations

import json
import math
from fractions import Fraction
from pathlib import Path

import pytest
from a2a_builders import write_episode
from PIL import Image

from chat_server import ChatServer, Reply
from taravln_local.backends.base import BackendError, Generation, GenerationConfig
from taravln_local.backends.credentials import Redactor, secret_fields
from taravln_local.backends.openai_chat import create, parse_completion
from taravln_local.backends.server_facts import MAX_FACT_CHARS
from taravln_local.data.validate import validate_episode_dir
from taravln_local.eval.cli import main
from taravln_local.messages import Conversation
from taravln_local.profiling import Profiler
from taravln_local.record import generation_facts

FWD_STOP = [{"time_range": [0.0, 2.0], "action": "[FORWARD]"}, {"time_range": [2.0, 999], "action": "[STOP]"}]
GEN = GenerationConfig(max_new_tokens=16)


def completion(finish_reason=None, model="m", usage=None, text="fine") -> dict:
    return {"model": model, "usage": usage or {"prompt_tokens": 3, "completion_tokens": 1},
            "choices": [{"message": {"role": "assistant", "content": text}, "finish_reason": finish_reason}]}


def nested(depth: int, inner: object = "stop") -> object:
    """``[[[...inner...]]]`` ``depth`` deep, built without recursion."""
    value = inner
    for _ in range(depth):
        value = [value]
    return value


def serve(body: str):
    """A server whose every answer is ``body`` (a JSON text), and a one-stage backend on it."""
    server = ChatServer(responder=lambda _: Reply("raw", raw_body=body)).start()
    backend = create({"base_url": server.base_url, "model": "m", "backoff": "0.01", "max_retries": "0"},
                     frozenset({"translate"}))
    return server, backend


def ask(body: str) -> Generation:
    server, backend = serve(body)
    try:
        [gen] = backend.chat([Conversation(system="s", user="hi", meta={"stage": "translate"})], GEN)
    finally:
        backend.close()
        server.stop()
    return gen


# ------------------------------------------------------------------------------ 3: server facts capped
@pytest.mark.parametrize("finish_reason, model, stored_reason, stored_model", [
    ("x" * 3_000_000, "m" * 3_000_000, "x" * MAX_FACT_CHARS, "m" * MAX_FACT_CHARS),
    ({"why": ["stop"]}, ["m"], None, None),
    (12345, 7.5, None, None),
    (True, None, None, None),
    ("stop", "qwen2.5-7b", "stop", "qwen2.5-7b"),  # honest facts pass unchanged
    ("length\ud800", "m", "length\ufffd", "m"),
])
def test_server_facts_are_type_checked_and_capped_at_the_backend_edge(finish_reason, model, stored_reason,
                                                                      stored_model):
    text, _, _, extra = parse_completion(completion(finish_reason, model))
    assert text == "fine"
    assert extra["finish_reason"] == stored_reason
    assert extra.get("served_model") == stored_model
    refused = extra.get("refused_facts", [])
    assert ("finish_reason" in refused) == (finish_reason not in (None, "stop") and stored_reason != finish_reason)


def test_a_3_mb_finish_reason_keeps_the_step_record_small():
    gen = ask(json.dumps(completion("x" * 3_000_000)))
    assert gen.error is None and gen.text == "fine"
    assert len(json.dumps(generation_facts(gen))) < 1000  # the old code stored all 3 MB in every step


# ------------------------------------------------------------------------------ 4: no recursion on bodies
def test_a_finish_reason_nested_600_deep_is_an_answer_not_an_internal_error():
    body = json.dumps(completion(nested(600)))
    assert len(body) < 1400  # a 1.2 KB body
    gen = ask(body)
    assert gen.error is None and gen.text == "fine"
    assert gen.extra["finish_reason"] is None and "finish_reason" in gen.extra["refused_facts"]


def test_the_redactor_and_the_secret_scan_do_not_recurse():
    redactor = Redactor("sk-live-0123456789")
    value, n = redactor.value({"a": nested(100_000, "echo sk-live-0123456789"), "b": "sk-live-0123456789"})
    assert n == 2 and value["b"] == "[REDACTED]"
    inner = value["a"]
    for _ in range(100_000):
        inner = inner[0]
    assert inner == "echo [REDACTED]"
    assert secret_fields({"x": nested(100_000, {"api_key": 1})}) == ["x" + "[0]" * 100_000 + ".api_key"]


# ------------------------------------------------------------------------------ 15: sampling keys refused
@pytest.mark.parametrize("extra", [
    {"temperature": 0.7}, {"top_p": 0.9}, {"top_k": 20}, {"seed": 3}, {"max_tokens": 4096},
    {"max_completion_tokens": 10}, {"n": 2}, {"min_p": 0.1}, {"n_predict": 5}, {"best_of": 2},
    {"options": {"num_predict": 5}}, {"options": {"temperature": 1.0}},
])
def test_sampling_keys_in_extra_body_are_refused_naming_the_key(extra):
    [(name, value)] = extra.items()
    if isinstance(value, dict):  # Ollama's options block: the key inside it is named
        [name] = value
    with pytest.raises(BackendError) as info:
        create({"base_url": "http://127.0.0.1:9/v1", "model": "m", "extra_body": json.dumps(extra)},
               frozenset({"translate"}))
    message = str(info.value)
    assert name in message and "\n" not in message


def test_other_extra_body_fields_still_pass():
    backend = create({"base_url": "http://127.0.0.1:9/v1", "model": "m",
                      "extra_body": json.dumps({"chat_template_kwargs": {"enable_thinking": False}, "priority": 1})},
                     frozenset({"translate"}))
    backend.close()


def test_a_deeply_nested_extra_body_is_one_line():
    with pytest.raises(BackendError, match="extra_body"):
        create({"base_url": "http://127.0.0.1:9/v1", "model": "m", "extra_body": "[" * 100_000},
               frozenset({"translate"}))


# ------------------------------------------------------------------------------ 16: numbers checked
@pytest.mark.parametrize("count", [-5, 10**30, 1e30, True, float("nan"), "12", None])
def test_odd_token_counts_never_reach_the_profile(count):
    usage = {"prompt_tokens": count, "completion_tokens": count}
    text, prompt_tokens, completion_tokens, extra = parse_completion(completion("stop", usage=usage))
    assert (prompt_tokens, completion_tokens) == (0, 0)  # unknown
    if count is not None:
        assert {"prompt_tokens", "completion_tokens"} <= set(extra["refused_facts"])
    profiler = Profiler()
    with profiler.batch("translate") as rec:
        rec.add([Generation(text=text, prompt_tokens=prompt_tokens, completion_tokens=completion_tokens,
                            latency_s=0.5, extra=extra)])
    stats = profiler.summary()["translate"]
    assert stats["prompt_tokens"] == stats["completion_tokens"] == 0


def test_honest_token_counts_are_kept():
    _, prompt_tokens, completion_tokens, extra = parse_completion(completion(
        "stop", usage={"prompt_tokens": 1200, "completion_tokens": 64}))
    assert (prompt_tokens, completion_tokens) == (1200, 64) and "refused_facts" not in extra


ODD_LENGTHS = ["1e308", "NaN", "Infinity", "-Infinity", "1e309", "-1e308"]


@pytest.mark.parametrize("length", ODD_LENGTHS)
def test_an_absurd_length_in_info_json_is_an_episode_problem_in_both_modes(tmp_path, length):
    ep = write_episode(tmp_path, "farm_1", [(0, 2.0, "[FORWARD]"), (2.0, 999, "[STOP]")])
    (ep / "info.json").write_text('{"episode_id": "farm_1", "instruction": "go", "length": %s}' % length)
    for strict in (False, True):
        v = validate_episode_dir(ep, strict=strict)
        assert v.first_fatal is not None and v.first_fatal.file == "info.json", (length, strict)
        assert "length" in v.first_fatal.message and "\n" not in v.first_fatal.reason


@pytest.mark.parametrize("length", ["-1.0", "-1", "0", "5.2", "120"])
def test_ordinary_lengths_stay_valid(tmp_path, length):
    ep = write_episode(tmp_path, "farm_1", [(0, 2.0, "[FORWARD]"), (2.0, 999, "[STOP]")])
    (ep / "info.json").write_text('{"episode_id": "farm_1", "instruction": "go", "length": %s}' % length)
    for strict in (False, True):
        assert validate_episode_dir(ep, strict=strict).first_fatal is None


@pytest.mark.parametrize("name, body, upstream", [
    ("label.json", "[" * 100_000, "RecursionError"),
    ("info.json", '{"instruction": "go", "length": 1' + "0" * 5000 + "}", "ValueError"),
])
def test_dataset_json_nested_past_the_stack_or_with_endless_digits_is_one_problem(tmp_path, name, body, upstream):
    ep = write_episode(tmp_path, "farm_1", [(0, 2.0, "[FORWARD]"), (2.0, 999, "[STOP]")])
    (ep / name).write_text(body)
    for strict in (False, True):
        fatal = validate_episode_dir(ep, strict=strict).first_fatal
        assert fatal.file == name and fatal.upstream_exception == upstream and len(fatal.reason) < 200


@pytest.mark.parametrize("stop", [1e12, -5.0])
def test_a_stop_time_no_recording_reaches_is_an_episode_problem(tmp_path, stop):
    """A STOP at 1e12 s made every variant's horizon a list of 5e12 frames (prepare and run hung)."""
    ep = write_episode(tmp_path, "farm_1", [(0, 1.0, "[FORWARD]"), (1.0, 999, "[STOP]")])
    (ep / "label.json").write_text(json.dumps([{"time_range": [0, stop], "action": "[FORWARD]"},
                                               {"time_range": [stop, stop + 1], "action": "[STOP]"}]))
    for strict in (False, True):
        kinds = [p.kind for p in validate_episode_dir(ep, strict=strict).problems if p.fatal]
        assert "stop_range" in kinds


def test_a_1e308_length_is_refused_by_check_and_aborted_by_run(tmp_path, capsys):
    ds = tmp_path / "ds"
    write_episode(ds, "farm_1", [(0, 2.0, "[FORWARD]"), (2.0, 999, "[STOP]")])
    write_episode(ds, "farm_2", [(0, 2.0, "[FORWARD]"), (2.0, 999, "[STOP]")])
    (ds / "farm_1" / "info.json").write_text('{"episode_id": "farm_1", "instruction": "go", "length": 1e308}')
    assert main(["prepare", "--output_path", str(ds), "--check"]) == 1
    err = capsys.readouterr().err
    assert [l for l in err.splitlines() if "problem:" in l and "farm_1: info.json: length" in l]
    assert main(["run", "--dataset", str(ds), "--output_path", str(tmp_path / "out"), "--model", "fixed",
                 "--bertscore", "off"]) == 0
    recs = {r["episode_id"]: r for r in map(json.loads, (tmp_path / "out" / "samples_a2a.jsonl").open())}
    assert recs["farm_1"]["status"] == "aborted" and "length" in recs["farm_1"]["abort_reason"]
    assert recs["farm_1"]["NE"] is None and recs["farm_2"]["status"] == "ok"
    assert all(r["NE"] is None or math.isfinite(r["NE"]) and r["NE"] < 1e6 for r in recs.values())


# ------------------------------------------------------------------------------ 12: one bad labels line
def write_labels(path: Path, lines: list[str]) -> Path:
    path.write_text("".join(line + "\n" for line in lines), encoding="utf-8")
    return path


def labels_entry(eid: str, video: str = "good.mp4", **over: object) -> dict:
    out = {"episode_id": eid, "video": video, "instruction": "Walk to the barrel and stop.", "length": -1.0,
           "label": FWD_STOP}
    out.update(over)
    return out


def test_each_bad_labels_line_is_one_problem_and_the_others_are_prepared(tmp_path, capsys):
    pytest.importorskip("av")
    from taravln_local.recordings.example import write_video

    videos = tmp_path / "v"
    videos.mkdir()
    write_video(videos / "good.mp4", [Fraction(i, 25) for i in range(75)], lambda i, t: Image.new("RGB", (64, 36)),
                rate=25)
    surrogate = json.dumps(labels_entry("farm_2")).replace("Walk to", "Walk \\ud800 to")
    labels = write_labels(tmp_path / "l.jsonl", [
        json.dumps(labels_entry("farm_1")),
        "[" * 100_000,
        surrogate,
        json.dumps(labels_entry("farm_" + "9" * 300)),
        json.dumps(labels_entry("farm_4")),
    ])
    assert main(["prepare", "--videos", str(videos), "--labels", str(labels), "--output_path", str(tmp_path / "ds"),
                 "--progress", "off"]) == 1
    lines = [l for l in capsys.readouterr().err.splitlines() if l.startswith("[taravln] problem:")]
    assert len(lines) == 3, lines
    assert lines[0].startswith("[taravln] problem: l.jsonl:2: not JSON")
    assert "l.jsonl:3: farm_2: " in lines[1] and "instruction" in lines[1]
    assert "l.jsonl:4: " in lines[2] and "episode_id" in lines[2] and len(lines[2]) < 400
    made = sorted(p.name for p in (tmp_path / "ds").iterdir() if not p.name.startswith("."))
    assert made == ["farm_1", "farm_4"]


@pytest.mark.parametrize("video, expected", [
    ("walk\u0000.mp4", "NUL"), ("~nobody-here-h19/walk.mp4", "nobody-here-h19"),
    ("v/" + "w" * 300 + ".mp4", "255 bytes"),
])
def test_a_video_name_no_file_system_can_look_up_is_a_problem_line(tmp_path, video, expected):
    from taravln_local.recordings.labels import read_labels

    labels = write_labels(tmp_path / "l.jsonl", [json.dumps(labels_entry("farm_1", video)),
                                                 json.dumps(labels_entry("farm_2"))])
    entries, problems = read_labels(labels)
    assert [e.episode_id for e in entries] == ["farm_2"]
    assert len(problems) == 1 and problems[0].startswith("l.jsonl:1: farm_1: video") and expected in problems[0]


# ------------------------------------------------------------------------------ 5: prepare bounds per video
def _video(path: Path, times, size=(64, 36), sar: Fraction | None = None, rate: int = 25) -> Path:
    """An H.264 clip with frames at ``times`` (seconds, multiples of 1/rate), optionally a sample aspect ratio."""
    import av

    time_base = Fraction(1, rate)
    with av.open(str(path), "w") as out:
        stream = out.add_stream("libx264", rate=rate)
        stream.width, stream.height = size
        stream.pix_fmt = "yuv420p"
        stream.codec_context.time_base = time_base
        if sar is not None:
            stream.codec_context.sample_aspect_ratio = sar
        for i, t in enumerate(times):
            frame = av.VideoFrame.from_image(Image.new("RGB", size, (i % 200, 90, 40)))
            frame.pts, frame.time_base = int(Fraction(t) / time_base), time_base
            for packet in stream.encode(frame):
                out.mux(packet)
        for packet in stream.encode():
            out.mux(packet)
    return path


def _huge_jpeg(path: Path, width: int, height: int) -> Path:
    """A real gray JPEG of ``width`` x ``height`` (one byte a pixel while it is made; a few hundred KB on disk)."""
    Image.new("L", (width, height), 128).save(path, "JPEG", quality=30)
    return path


def test_a_clip_whose_last_frame_is_at_3600_s_is_sampled_only_to_the_horizon(tmp_path):
    pytest.importorskip("av")
    from taravln_local.recordings.checks import sampling_bound
    from taravln_local.recordings.frames import sample_video

    video = _video(tmp_path / "long.mp4", [Fraction(i, 25) for i in range(75)] + [3600])
    written = []

    def emit(t, image):
        written.append(str(t))
        assert len(written) < 200, "sampling goes on past the decision horizon"

    summary = sample_video(video, emit, until=sampling_bound(FWD_STOP))
    # STOP at 2.0: every variant reads 0'0 .. 2'8; one second of margin gives 0'0 .. 3'8
    assert written[-1] == "3'8" and len(written) == 20 == summary.grid_frames
    assert summary.stopped_at_s == pytest.approx(3.8) and summary.end_s >= 3600


def test_prepare_writes_the_horizon_of_a_3600_s_clip_and_not_one_frame_per_0_2_s(tmp_path, capsys):
    pytest.importorskip("av")
    videos = tmp_path / "v"
    videos.mkdir()
    _video(videos / "long.mp4", [Fraction(i, 25) for i in range(75)] + [3600])
    labels = write_labels(tmp_path / "l.jsonl", [json.dumps(labels_entry("farm_1", "long.mp4"))])
    assert main(["prepare", "--videos", str(videos), "--labels", str(labels), "--output_path", str(tmp_path / "ds"),
                 "--progress", "off"]) == 0
    frames = sorted((tmp_path / "ds" / "farm_1" / "frames").iterdir())
    assert len(frames) == 20  # the old code wrote 18,001 (one per 0.2 s up to 3600 s)
    assert main(["prepare", "--output_path", str(tmp_path / "ds"), "--check"]) == 0


def test_a_huge_picture_is_refused_from_the_header_before_decoding(tmp_path, monkeypatch):
    av = pytest.importorskip("av")
    from taravln_local.recordings.frames import VideoError, sample_video

    video = _huge_jpeg(tmp_path / "bomb.mp4", 6000, 6000)  # 36 MP: over the 8192x4320 bound, cheap to make
    decoded = []
    real_decode = av.container.InputContainer.decode

    def counting_decode(self, *args, **kwargs):
        for frame in real_decode(self, *args, **kwargs):
            decoded.append(frame)
            yield frame

    monkeypatch.setattr(av.container.InputContainer, "decode", counting_decode)
    with pytest.raises(VideoError) as info:
        sample_video(video, lambda t, image: None)
    assert "6000x6000" in str(info.value) and "\n" not in str(info.value)
    assert decoded == []  # refused from the stream header: nothing was decoded


def test_an_absurd_sample_aspect_ratio_is_refused_and_a_moderate_one_resized_once(tmp_path, monkeypatch):
    pytest.importorskip("av")
    from taravln_local.recordings.frames import VideoError, sample_video

    # FFmpeg keeps a 255:1 ratio only where height / 255 is at least one pixel: a 64x256 picture, shown 16320x256
    wide = _video(tmp_path / "wide.mp4", [Fraction(i, 25) for i in range(30)], size=(64, 256), sar=Fraction(255, 1))
    with pytest.raises(VideoError) as info:
        sample_video(wide, lambda t, image: None)
    assert "aspect" in str(info.value) and "255:1" in str(info.value) and "\n" not in str(info.value)

    anamorphic = _video(tmp_path / "ana.mp4", [Fraction(i, 25) for i in range(30)], size=(48, 36),
                        sar=Fraction(4, 3))
    resizes = []
    real_resize = Image.Image.resize

    def counting_resize(self, *args, **kwargs):
        resizes.append(self.size)
        return real_resize(self, *args, **kwargs)

    monkeypatch.setattr(Image.Image, "resize", counting_resize)
    pictures = []
    summary = sample_video(anamorphic, lambda t, image: pictures.append(image.size), fit="letterbox")
    assert pictures and all(size == (640, 360) for size in pictures)
    # 48x36 stored at 4:3 pixels is a 64x36 (16:9) picture: one resize per distinct frame, from the stored size
    assert resizes and all(size == (48, 36) for size in resizes) and len(resizes) <= summary.frames_decoded
    assert (summary.width, summary.height) == (64, 36)
