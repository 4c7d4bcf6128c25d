"""The ``hf`` backend against hostile checkpoints (issue 7, item 13).

Weights: only safetensors (or GGUF) load unless ``allow_pickle=1``, for folders and hub ids alike, and a
broken checkpoint is one ``error:`` line with exit status 2, never a traceback.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

pytest.importorskip("transformers")
torch = pytest.importorskip("torch")

from taravln_local.backends.base import BackendError, GenerationConfig  # noqa: E402
from taravln_local.backends.hf import create  # noqa: E402
from taravln_local.eval.cli import main  # noqa: E402
from taravln_local.messages import Conversation  # noqa: E402
from taravln_local.testing import tiny_model_path  # noqa: E402

GREEDY = GenerationConfig(max_new_tokens=6)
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
