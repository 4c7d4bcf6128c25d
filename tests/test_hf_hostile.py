"""The ``hf`` backend against hostile checkpoints and memory pressure (issue 7, items 13 and 14).

Weights: only safetensors (or GGUF) load unless ``allow_pickle=1``, for folders and hub ids alike, and a
broken checkpoint is one ``error:`` line with exit status 2, never a traceback. Out of memory: a batch
that does not fit is halved and retried down to 1, with the same greedy answers; the error is injected by
wrapping the real model's ``generate`` ("test by injecting the error"), everything else is the real
tiny model.
"""

from __future__ import annotations

import contextlib
import json
import shutil
from pathlib import Path

import pytest

pytest.importorskip("transformers")
torch = pytest.importorskip("torch")

from taravln_local.backends.base import BackendError, GenerationConfig  # noqa: E402
from taravln_local.backends.hf.backend import create  # noqa: E402
from taravln_local.eval.cli import main  # noqa: E402
from taravln_local.messages import Conversation, ImagePart, TextPart  # noqa: E402
from taravln_local.record import generation_facts  # noqa: E402
from taravln_local.testing import tiny_model_path  # noqa: E402

GREEDY = GenerationConfig(max_new_tokens=4)
TEXT_ROLES = frozenset({"translate", "stl"})
SYSTEM = "You rewrite navigation instructions for a farm robot. Keep every landmark and every turn."


def translate(i: int) -> Conversation:
    return Conversation(system=SYSTEM, user="go go forward umm " * (i + 1), meta={"stage": "translate"})


@pytest.fixture(scope="module")
def llm():
    return create({"llm": "tiny:qwen2"}, TEXT_ROLES)


# ---------------------------------------------------------------------------------------------------
# Item 13: which weights load


def copy_model(kind: str, dest: Path, pickled: bool = False) -> Path:
    """A copy of a tiny model folder; ``pickled``: its weights as ``pytorch_model.bin`` instead."""
    src = tiny_model_path(kind)
    shutil.copytree(src, dest)
    if pickled:
        from safetensors.torch import load_file

        torch.save(load_file(str(dest / "model.safetensors")), dest / "pytorch_model.bin")
        (dest / "model.safetensors").unlink()
    return dest


def fake_hub_cache(root: Path, repo: str, monkeypatch) -> Path:
    """``repo`` as the offline HF cache holds a download of it: refs/main -> snapshots/<commit>/files."""
    from huggingface_hub import constants

    folder = root / f"models--{repo.replace('/', '--')}"
    commit = "0" * 40
    copy_model("qwen2", folder / "snapshots" / commit, pickled=True)
    (folder / "refs").mkdir()
    (folder / "refs" / "main").write_text(commit)
    monkeypatch.setattr(constants, "HF_HUB_CACHE", str(root))
    monkeypatch.setattr(constants, "HF_HUB_OFFLINE", True)
    return folder


def test_a_pickle_only_folder_is_refused_unless_allow_pickle(tmp_path, llm):
    folder = copy_model("qwen2", tmp_path / "bin-only", pickled=True)
    with pytest.raises(BackendError, match=r"only pickled weights \(pytorch_model\.bin\).*allow_pickle=1"):
        create({"llm": str(folder)}, TEXT_ROLES)
    trusted = create({"llm": str(folder), "allow_pickle": "1"}, TEXT_ROLES)
    assert trusted.describe()["allow_pickle"] is True
    assert llm.describe()["allow_pickle"] is False
    # The same tensors, pickled: the same greedy answer.
    assert trusted.chat([translate(0)], GREEDY)[0].text == llm.chat([translate(0)], GREEDY)[0].text
    with pytest.raises(BackendError, match="allow_pickle='maybe' is not true/false"):
        create({"llm": str(folder), "allow_pickle": "maybe"}, TEXT_ROLES)


def test_a_pickle_only_hub_id_is_refused_too(tmp_path, monkeypatch):
    fake_hub_cache(tmp_path / "hub", "tinyorg/tiny-bin", monkeypatch)
    with pytest.raises(BackendError, match=r"'tinyorg/tiny-bin'.*only pickled weights.*allow_pickle=1"):
        create({"llm": "tinyorg/tiny-bin"}, TEXT_ROLES)
    backend = create({"llm": "tinyorg/tiny-bin", "allow_pickle": "true"}, TEXT_ROLES)
    assert backend.models["llm"].model is not None


def _corrupt_header(folder: Path) -> str:
    (folder / "model.safetensors").write_bytes(b"\xff" * 100)
    return "model.safetensors: SafetensorError: Error while deserializing header"


def _truncate(folder: Path) -> str:
    path = folder / "model.safetensors"
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    return "model.safetensors: SafetensorError: Error while deserializing header"


def _broken_pickle(folder: Path) -> str:
    (folder / "model.safetensors").unlink()
    (folder / "pytorch_model.bin").write_bytes(b"\x80\x04 not a pickle at all" * 8)
    return "pytorch_model.bin: not a readable weights pickle (UnpicklingError: Unsupported operand"


def _mismatched_config(folder: Path) -> str:
    config = json.loads((folder / "config.json").read_text())
    config["intermediate_size"] = 96  # the tensors are 128 wide
    (folder / "config.json").write_text(json.dumps(config))
    return "model.safetensors: its tensors do not match config.json (model.layers.{0, 1}.mlp."


def _no_weights(folder: Path) -> str:
    (folder / "model.safetensors").unlink()
    return "OSError: Error no file named model.safetensors found in directory"


def _broken_config(folder: Path) -> str:
    (folder / "config.json").write_text('{"model_type": ')
    return "config.json: Expecting value"


@pytest.mark.parametrize("kind,slot,breakage,extra", [
    ("qwen2", "llm", _corrupt_header, ""),
    ("qwen2", "llm", _truncate, ""),
    ("qwen2", "llm", _broken_pickle, ",allow_pickle=1"),
    ("qwen2", "llm", _mismatched_config, ""),
    ("qwen2", "llm", _no_weights, ""),
    ("qwen2", "llm", _broken_config, ""),
    ("qwen2.5-vl", "vlm", _truncate, ""),
])
def test_a_broken_checkpoint_is_one_line_and_exit_2(kind, slot, breakage, extra, tmp_path, capsys):
    folder = copy_model(kind, tmp_path / "model")
    expected = breakage(folder)
    other = "vlm=tiny:qwen2.5-vl" if slot == "llm" else "llm=tiny:qwen2"
    rc = main(["run", "--dataset", "demo", "--output_path", str(tmp_path / "out"), "--model", "hf",
               "--model_args", f"{slot}={folder},{other}{extra}"])
    err = capsys.readouterr().err
    assert rc == 2 and "Traceback" not in err
    # Besides our own [taravln] notes, only transformers' progress bar may be there (it draws on every load).
    lines = [line for line in err.splitlines() if line and not line.startswith(("[taravln]", "Loading weights"))]
    assert len(lines) == 1 and lines[0].startswith("error: hf: "), err
    assert expected in lines[0] and str(folder) in lines[0]
    assert not (tmp_path / "out" / "results.json").exists()


# ---------------------------------------------------------------------------------------------------
# Item 14: out of memory halves the batch


@contextlib.contextmanager
def out_of_memory_when(model, too_big, error=None):
    """The model's real ``generate``, except that it raises an out-of-memory error when
    ``too_big(input_ids)``; yields the batch sizes ``generate`` was called with."""
    sizes = []
    original = model.generate

    def generate(*args, **kwargs):
        ids = kwargs["input_ids"]
        sizes.append(ids.shape[0])
        if too_big(ids):
            raise error or torch.OutOfMemoryError("CUDA out of memory. Tried to allocate 2.00 GiB")
        return original(*args, **kwargs)

    model.generate = generate
    try:
        yield sizes
    finally:
        del model.generate


def answers(gens):
    return [(g.text, g.prompt_tokens, g.completion_tokens, g.error) for g in gens]


def test_out_of_memory_halves_the_batch_with_the_same_answers_and_remembers_the_size():
    backend = create({"llm": "tiny:qwen2"}, TEXT_ROLES)  # its own: the settled size is per model
    model = backend.models["llm"]
    convs = [translate(i) for i in range(5)]
    reference = backend.chat(convs, GREEDY)  # also the one-off prefix-reuse check
    assert all("oom_batch_size" not in g.extra for g in reference) and model.backoff.settled is None
    with out_of_memory_when(model.model, lambda ids: ids.shape[0] > 2) as sizes:
        gens = backend.chat(convs, GREEDY)
    assert sizes == [5, 3, 2, 2, 1]  # 5 does not fit, nor 3; 2 does, and the rest follow at 2
    assert answers(gens) == answers(reference)  # greedy answers do not depend on the split
    assert [g.extra["oom_batch_size"] for g in gens] == [2, 2, 2, 2, 1]
    assert [g.extra["batch_size"] for g in gens] == [2, 2, 2, 2, 1]
    assert all(g.extra["prefix_cached_tokens"] >= 16 for g in gens)  # each half planned its own reuse
    assert generation_facts(gens[0])["oom_batch_size"] == 2  # it lands in the records
    assert backend.describe()["models"]["llm"]["oom_batch_size"] == 2
    with out_of_memory_when(model.model, lambda ids: ids.shape[0] > 2) as sizes:
        later = backend.chat(convs[:4], GREEDY)
    assert sizes == [2, 2]  # later batches start at the settled size: no out-of-memory at every step
    assert answers(later) == answers(reference[:4])
    backend.close()
    assert backend.describe()["models"]["llm"]["oom_batch_size"] == 2  # kept for results.json


def test_a_conversation_that_never_fits_fails_alone_and_not_transiently(llm):
    convs = [translate(i) for i in range(4)]
    reference = llm.chat(convs, GREEDY)
    longest = max(g.prompt_tokens for g in reference)  # the last one: prompts grow with i
    llm.models["llm"].backoff.settled = None
    with out_of_memory_when(llm.models["llm"].model, lambda ids: ids.shape[1] >= longest) as sizes:
        gens = llm.chat(convs, GREEDY)
    assert sizes == [4, 2, 2, 1, 1]  # the batch holding the longest prompt halves down to it alone
    assert answers(gens[:3]) == answers(reference[:3])
    assert [g.extra["oom_batch_size"] for g in gens] == [2, 2, 1, 1]
    failed = gens[3]
    assert failed.text == "" and failed.error_transient is False
    assert failed.error == "hf: out of memory at batch size 1 (CUDA out of memory. Tried to allocate 2.00 GiB)"
    llm.models["llm"].backoff.settled = None


MPS_OOM = RuntimeError("MPS backend out of memory (MPS allocated: 17.2 GB, other allocations: 1.1 GB)")


@pytest.mark.parametrize("error,caught", [
    (torch.OutOfMemoryError("CUDA out of memory. Tried to allocate 2.00 GiB"), True),
    (MPS_OOM, True),
    (RuntimeError("CUDA error: out of memory"), True),
    (RuntimeError("[enforce fail at alloc_cpu.cpp:127] err == 0. DefaultCPUAllocator: can't allocate memory: "
                  "you tried to allocate 100000000000000 bytes. Error code 12 (Cannot allocate memory)"), True),
    (MemoryError(), True),
    (RuntimeError("shape mismatch"), False),
    (ValueError("out of memory"), False),
])
def test_what_counts_as_out_of_memory(error, caught):
    from taravln_local.backends.hf.oom import is_out_of_memory

    assert is_out_of_memory(error) is caught


@pytest.mark.parametrize("error", [MPS_OOM, RuntimeError("shape mismatch")])
def test_only_out_of_memory_is_retried(error, llm):
    model = llm.models["llm"]
    model.backoff.settled = None
    convs = [translate(i) for i in range(2)]
    with out_of_memory_when(model.model, lambda ids: ids.shape[0] > 1, error=error) as sizes:
        if error is MPS_OOM:
            assert all(g.error is None for g in llm.chat(convs, GREEDY))
        else:
            with pytest.raises(RuntimeError, match="shape mismatch"):  # a real bug is neither retried nor hidden
                llm.chat(convs, GREEDY)
    assert sizes == ([2, 1, 1] if error is MPS_OOM else [2])
    model.backoff.settled = None


def test_a_navigator_batch_backs_off_with_the_same_answers(tmp_path):
    from PIL import Image

    frames = []
    for i in range(2):
        frames.append(tmp_path / f"f{i}.jpg")
        Image.new("RGB", (640, 360), (50 * i, 120, 30)).save(frames[-1])
    backend = create({"vlm": "tiny:qwen2.5-vl", "max_pixels": "12544"}, frozenset({"decide"}))  # few tokens: fast
    convs = [Conversation(system="You are a navigator. Answer <action>...</action>.",
                          user=[TextPart("Subtasks: go" + " far" * i + ". Frame:"), ImagePart(f)],
                          meta={"stage": "decide"}) for i, f in enumerate(frames)]
    short = GenerationConfig(max_new_tokens=3)
    reference = backend.chat(convs, short)
    with out_of_memory_when(backend.models["vlm"].model, lambda ids: ids.shape[0] > 1) as sizes:
        gens = backend.chat(convs, short)
    assert sizes == [2, 1, 1]  # each conversation re-encoded with its own frame
    assert answers(gens) == answers(reference)
    assert [g.extra["visual_tokens"] for g in gens] == [g.extra["visual_tokens"] for g in reference]
    assert [g.extra["oom_batch_size"] for g in gens] == [1, 1]


# ------------------------------------------------------------------ issue 29: the default pixel budget of a frame
@pytest.mark.parametrize("kind, checkpoint_max, dataset_tokens, huge_tokens", [
    ("qwen2.5-vl", 12845056, 299, 289),  # 640x360 -> 364x644; 4096x4096 -> 476x476 (17 x 17 tokens)
    ("qwen3-vl", 16777216, 220, 196),  # 640x360 -> 352x640; 4096x4096 -> 448x448 (14 x 14)
])
def test_a_huge_frame_costs_a_dataset_frames_tokens_and_a_dataset_frame_is_untouched(tmp_path, kind, checkpoint_max,
                                                                                    dataset_tokens, huge_tokens):
    """Issue 29 (Also). Was: with no max_pixels a 4096x4096 frame was 16,384 visual tokens (359 s, 3 GB)."""
    from PIL import Image

    Image.new("RGB", (4096, 4096), (90, 140, 60)).save(tmp_path / "huge.jpg", quality=90)
    Image.new("RGB", (640, 360), (60, 120, 30)).save(tmp_path / "frame.jpg")

    def ask(backend, frame):
        conv = Conversation(system="You are a navigator.", user=[TextPart("Frame:"), ImagePart(tmp_path / frame)],
                            meta={"stage": "decide"})
        [gen] = backend.chat([conv], GREEDY)
        return gen

    default = create({"vlm": f"tiny:{kind}"}, frozenset({"decide"}))
    own = create({"vlm": f"tiny:{kind}", "max_pixels": str(checkpoint_max)}, frozenset({"decide"}))
    try:
        # a dataset frame: the same tokens and the same answer as under the checkpoint's own budget
        mine, theirs = ask(default, "frame.jpg"), ask(own, "frame.jpg")
        assert mine.extra["visual_tokens"] == theirs.extra["visual_tokens"] == [dataset_tokens]
        assert mine.text == theirs.text and mine.prompt_tokens == theirs.prompt_tokens
        assert ask(default, "huge.jpg").extra["visual_tokens"] == [huge_tokens]
        info, explicit = default.describe(), own.describe()
        assert info["max_pixels_from"] == "640x360 frame (default)" and info["max_pixels"] < checkpoint_max
        assert explicit["max_pixels"] == checkpoint_max and explicit["max_pixels_from"] == "model_args"
    finally:
        default.close()
        own.close()


def test_the_budgets_rounding_is_qwens_own():
    """The default budget is computed as Qwen's processors resize (frame_budget.rounded_size), so it is exactly
    a dataset frame's resized size: checked against qwen-vl-utils' smart_resize over many sizes and budgets."""
    smart_resize = pytest.importorskip("qwen_vl_utils").smart_resize
    from taravln_local.backends.frame_budget import rounded_size

    for height in range(1, 4097, 37):
        for width in (7, 200, 360, 640, 1279, 4096):
            if max(height, width) / min(height, width) >= 200:  # Qwen refuses these outright
                continue
            for factor, low, high in ((28, 3136, 234416), (32, 65536, 225280), (28, 3136, 12845056), (28, 56, 57600)):
                assert rounded_size(height, width, factor, low, high) == smart_resize(height, width, factor, low, high)
