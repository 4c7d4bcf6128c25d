"""What many test files need to drive the CLI and read what a run wrote, in one place.

Tests import it like the other modules in ``tests/`` (pytest puts the folder on ``sys.path``)::

    from helpers import read_results, read_samples, run_cli, samples_by_id

    run_cli("run", "--dataset", ds, "--output_path", out, "--model", "random")   # asserts exit 0
    res = run_cli("run", "--dataset", ds, "--output_path", out, "--seed", 5, expect=2)
    assert "different config" in res.err
    recs = samples_by_id(out)              # {"farm_1": {...}, ...}
    assert read_results(out)["n-samples"]["effective"] == len(recs)

``run_cli`` calls ``taravln_local.eval.cli.main`` in this process, which skips the 1-2 s interpreter and
import start-up a subprocess pays; ``run_cli_process`` is for the tests that need a real process (a lock
held by another pid, a kill, a launcher).
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

from taravln_local.outputs.layout import FolderLayout

#: how a test names an argument: text, a number or a path (each passed on as its text)
Arg = str | int | float | os.PathLike


@dataclass(frozen=True)
class CliResult:
    """What one CLI invocation left: its exit code and everything it wrote to stdout and stderr."""

    code: int
    out: str
    err: str


def _argv(args: tuple[Arg, ...]) -> list[str]:
    return [os.fspath(a) if isinstance(a, os.PathLike) else str(a) for a in args]


def run_cli(*args: Arg, expect: int | None = 0) -> CliResult:
    """Run ``python -m taravln_local.eval *args`` in this process and capture its streams.

    ``expect`` is the exit code the test needs (the stderr tail is in the failure message); ``None``
    returns whatever came. argparse's ``SystemExit`` (bad flags, ``--help``) becomes the exit code; any
    other exception (``--fail_fast``) propagates. The streams are also written on to ``sys.stdout`` and
    ``sys.stderr`` afterwards, so ``capsys`` reads them as if ``main`` had been called directly.
    """
    from taravln_local.eval.cli import main

    out, err = io.StringIO(), io.StringIO()
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                code = main(_argv(args))
            except SystemExit as exc:  # argparse exits instead of returning
                code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 2)
    finally:
        # echoed, so a test's capsys (and pytest's report of a failure) still sees what the command said
        sys.stdout.write(out.getvalue())
        sys.stderr.write(err.getvalue())
    result = CliResult(int(code or 0), out.getvalue(), err.getvalue())
    if expect is not None:
        assert result.code == expect, f"exit {result.code}, wanted {expect}:\n{result.err[-3000:]}"
    return result


def cli_command(*args: Arg) -> list[str]:
    """The argv of the CLI as its own process (for ``Popen`` where a test kills or races it)."""
    return [sys.executable, "-m", "taravln_local.eval", *_argv(args)]


def run_process(*argv: Arg, expect: int | None = 0, env: dict[str, str] | None = None,
                timeout: float = 120, cwd: Path | None = None) -> CliResult:
    """Run ``argv`` as a process and capture its streams; ``expect`` as in :func:`run_cli`."""
    proc = subprocess.run(_argv(argv), env=env, cwd=cwd, capture_output=True, text=True, timeout=timeout)
    result = CliResult(proc.returncode, proc.stdout, proc.stderr)
    if expect is not None:
        assert result.code == expect, f"exit {result.code}, wanted {expect}:\n{result.err[-3000:]}"
    return result


def run_script(script: Path, *args: Arg, expect: int | None = 0, timeout: float = 600) -> CliResult:
    """Run a Python script of the repository (``bench/*.py``) with this interpreter."""
    return run_process(sys.executable, script, *args, expect=expect, timeout=timeout)


def run_cli_process(*args: Arg, expect: int | None = 0, env: dict[str, str] | None = None,
                    timeout: float = 120) -> CliResult:
    """Like :func:`run_cli`, in a fresh interpreter: for what only a real process shows (pids, signals,
    module-level state, a launcher's environment)."""
    return run_process(*cli_command(*args), expect=expect, env=env, timeout=timeout)


def read_jsonl(path: Path, *, missing_ok: bool = False) -> list[dict]:
    """The JSON values of a JSON-lines file, one per line. Strict by default: a blank or broken line
    raises, as does a missing file; ``missing_ok`` (a folder watched while a run writes it) reads a
    missing file as ``[]`` and skips blank lines."""
    path = Path(path)
    if missing_ok and not path.exists():
        return []
    lines = path.read_text(encoding="utf-8").splitlines()
    return [json.loads(line) for line in lines if line.strip() or not missing_ok]


def read_samples(out: Path, *, missing_ok: bool = False) -> list[dict]:
    """The records of ``out/samples_a2a.jsonl`` in file order (see :func:`read_jsonl` for ``missing_ok``)."""
    return read_jsonl(FolderLayout(Path(out)).samples, missing_ok=missing_ok)


def samples_by_id(out: Path) -> dict[str, dict]:
    """The records of ``out`` keyed by episode id (a later line for the same id wins, as in a dict)."""
    return {r["episode_id"]: r for r in read_samples(out)}


def read_results(out: Path) -> dict:
    """``out/results.json`` as written."""
    return json.loads(FolderLayout(Path(out)).results.read_text(encoding="utf-8"))


def write_run_folder(out: Path, records: list, **config) -> Path:
    """A hand-written output folder: ``records`` (:class:`~taravln_local.record.EpisodeRecord`) as its
    ``samples_a2a.jsonl`` and the ``results.json`` a run would write for them, under a config block of
    ``command = "run"``, a hash, a dataset path, protocol faithful / variant tara and ``config`` on top. Each
    record gets the hash and the protocol labels, so ``report`` reads the folder as a finished run::

        write_run_folder(tmp / "a", [EpisodeRecord("farm_1", "farm", SR=1, NE=0.5, ISR=[2, 2])], label="A")
    """
    import time

    from taravln_local.outputs.results import build_results, write_results
    from taravln_local.outputs.samples import SamplesFile

    out = Path(out)
    block = {"hash": "0" * 16, "command": "run", "dataset_path": "/data/A2A-MI", "protocol": "faithful",
             "protocol_variant": "tara", "complexity": "auto", **config}
    for r in records:
        r.config_hash, r.protocol, r.protocol_variant = block["hash"], block["protocol"], block["protocol_variant"]
    SamplesFile.write_all(FolderLayout(out).samples, records)
    write_results(out, build_results(records, config=block, prompt_hashes={}, profile=None, started=time.time(),
                                     complexity=block["complexity"]))
    return out


def copy_of(finished: Path, tmp_path: Path, name: str = "run") -> Path:
    """A copy of a finished run's folder to edit (its lock files left out), so a module's one run serves many tests."""
    dst = tmp_path / name
    shutil.copytree(finished, dst, ignore=shutil.ignore_patterns(".taravln*"))
    return dst
