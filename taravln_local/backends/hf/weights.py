"""Which checkpoint files the ``hf`` backend loads, and one line -- never a traceback -- when they cannot.

Pickled weights (``pytorch_model*.bin``) can run code while they are read, so only safetensors and GGUF
load by default: ``use_safetensors=True`` goes to every ``from_pretrained`` call, hub ids included, and a
local folder that holds only ``.bin`` files is refused before anything is read. ``allow_pickle=1`` in
``--model_args`` opts in for a checkpoint you trust (torch still unpickles it with ``weights_only=True``);
it changes what may load, so unlike ``batch_size`` it is part of the run's config hash. Better, convert
once: ``from_pretrained(folder).save_pretrained(new_folder)`` writes safetensors in transformers 5.

A checkpoint that fails to load -- a corrupt or truncated safetensors file, a broken pickle, tensors whose
shapes do not match ``config.json``, a hub id missing from the offline cache -- is a :class:`BackendError`
naming the file and the reason, which the CLI prints as one line with exit status 2. transformers' load
report (the table of mismatched or missing keys it logs) is held while loading: shown as usual when the
load succeeds, folded into that line when it fails.

    kw = weights_kwargs(src, allow_pickle=False)       # {"use_safetensors": True}
    model = load_weights(AutoModelForCausalLM, src, {**kw, "dtype": torch.float32}, allow_pickle=False)
"""

from __future__ import annotations

import contextlib
import logging
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from taravln_local.backends.base import BackendError

log = logging.getLogger(__name__)

PICKLE_GLOB = "*.bin"  # pytorch_model.bin and its shards pytorch_model-00001-of-00002.bin
_REASON_CHARS = 300
_ANSI = re.compile(r"\x1b\[[0-9;]*m")


def _pickle_refusal(src: Any, files: list[str]) -> BackendError:
    shown = ", ".join(files[:2]) + (f" and {len(files) - 2} more" if len(files) > 2 else "")
    return BackendError(
        f"hf: {src.name!r} ({src.path}) has only pickled weights ({shown}), which can run code when loaded; "
        "convert them to safetensors (from_pretrained(folder).save_pretrained(new_folder) in transformers 5) "
        "or pass allow_pickle=1 in --model_args if you trust them")


def local_folder(src: Any) -> Path | None:
    """The folder the weights are read from: the model folder, or a hub id's snapshot in the local cache."""
    path = Path(src.path)
    if path.is_dir():
        return path
    try:
        from huggingface_hub import snapshot_download

        return Path(snapshot_download(src.path, local_files_only=True))
    except Exception:  # not cached (or not a valid repo id): transformers' own error says so
        return None


def weights_kwargs(src: Any, allow_pickle: bool) -> dict[str, Any]:
    """``from_pretrained`` keywords that choose the weight format; refuses a pickle-only folder up front."""
    if src.gguf_file:
        return {"gguf_file": src.gguf_file}
    if allow_pickle:
        return {}  # transformers' own order: safetensors where present, else .bin
    path = Path(src.path)
    if path.is_dir() and not any(path.glob("*.safetensors")):
        pickles = sorted(p.name for p in path.glob(PICKLE_GLOB))
        if pickles:
            raise _pickle_refusal(src, pickles)
    return {"use_safetensors": True}


class _Held(logging.Handler):
    def __init__(self) -> None:
        super().__init__(logging.DEBUG)
        self.records: list[logging.LogRecord] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.records.append(record)

    def text(self) -> str:
        return _ANSI.sub("", "\n".join(r.getMessage() for r in self.records))


@contextlib.contextmanager
def held_transformers_log() -> Iterator[_Held]:
    """transformers' log records while loading, passed on to its usual handlers only if the load succeeds."""
    logger = logging.getLogger("transformers")
    held, saved = _Held(), logger.handlers[:]
    logger.handlers = [held]
    try:
        yield held
    finally:
        logger.handlers = saved
    for record in held.records:  # reached only on success: a failed load's report goes into its error
        for handler in saved:
            if record.levelno >= handler.level:
                handler.handle(record)


def load_weights(auto_class: Any, src: Any, kwargs: dict[str, Any], allow_pickle: bool) -> Any:
    """``auto_class.from_pretrained(src.path, **kwargs)``; any failure is one BackendError line."""
    try:
        with held_transformers_log() as held:
            return auto_class.from_pretrained(src.path, **kwargs)
    except BackendError:
        raise
    except Exception as exc:
        log.debug("hf: loading %s failed", src.path, exc_info=True)
        folder = local_folder(src)
        if not allow_pickle and not src.gguf_file and folder is not None \
                and not any(folder.glob("*.safetensors")) and any(folder.glob(PICKLE_GLOB)):
            raise _pickle_refusal(src, sorted(p.name for p in folder.glob(PICKLE_GLOB))) from None
        where = _culprit(src, folder, exc)
        raise BackendError(f"hf: cannot load the weights of {src.name!r} from {where}: {reason(exc, held.text())}"
                           ) from None


def _culprit(src: Any, folder: Path | None, exc: BaseException) -> str:
    """The weight file that failed: named in the error, the only one, or the first whose header is bad."""
    if folder is None:
        return src.path
    if src.gguf_file:
        return str(folder / src.gguf_file)
    files = sorted(folder.glob("*.safetensors")) or sorted(folder.glob(PICKLE_GLOB))
    message = str(exc)
    named = [f for f in files if f.name in message]
    if named:
        return str(named[0])
    if len(files) == 1:
        return str(files[0])
    for f in files:
        if f.suffix == ".safetensors" and _bad_safetensors(f):
            return str(f)
    return str(folder)


def _bad_safetensors(path: Path) -> bool:
    try:
        from safetensors import safe_open

        with safe_open(str(path), framework="pt"):
            return False
    except Exception:  # header unreadable, or the file shorter than its header says
        return True


def reason(exc: BaseException, report: str = "") -> str:
    """Why a load failed, in one line of at most ~300 characters."""
    text = str(exc)
    if "ignore_mismatched_sizes" in text or "size mismatch" in text:
        first = next((line for line in report.splitlines() if "MISMATCH" in line and "|" in line), "")
        detail = " ".join(" ".join(first.split("|")[::2]).split()) if first else one_line(text)
        return f"its tensors do not match config.json ({detail})"
    unpickler = re.search(r"WeightsUnpickler error:\s*(.+)", text)
    if unpickler:
        return f"not a readable weights pickle ({type(exc).__name__}: {unpickler.group(1).strip()})"
    return f"{type(exc).__name__}: {one_line(text)}"


def one_line(text: str) -> str:
    line = " ".join(_ANSI.sub("", text).split())
    return line if len(line) <= _REASON_CHARS else line[: _REASON_CHARS - 1] + "\u2026"
