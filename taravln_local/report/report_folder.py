"""A report owns its ``--output_path``: each report writes a fresh set of files there, and nothing else.

Reports are re-made into the same folder (a sweep's ``report/`` after every new row), and a set of files
is only true together: an old ``table_ablation.md`` or ``episodes/farm_1.png`` left beside a new
``index.html`` that says Table 2 was skipped would be read as part of it. So before writing,
:func:`claim_report_folder` removes what an earlier report wrote -- only the files a report writes
(:data:`REPORT_FILES`, and PNGs under ``episodes/``) -- and refuses, with one line, a folder holding
anything else (a run's ``samples_a2a.jsonl``, a user's notes): that is not a report folder, and a report
must not write its files in among them.

    claim_report_folder(Path("out/report"))   # made if missing; an earlier report's files removed
"""

from __future__ import annotations

import stat
from pathlib import Path

from taravln_local.data.load import INSTRUCTION_FIELDS
from taravln_local.errors import UsageError

# the method tables, written once per instruction field when a report is split by field (``table_comparison_MIa``)
_PER_FIELD = {"table_comparison": ("md", "csv", "tex"), "table_paired": ("md", "csv", "tex"),
              "table_ablation": ("md", "csv", "tex"), "per_scene": ("md", "csv"), "ablation": ("png",)}
_TABLES = {**_PER_FIELD, "table_repair": ("md", "csv", "tex"), "latency": ("md", "png")}
#: every file a report writes at the top of its folder
REPORT_FILES = frozenset({"index.html"}
                         | {f"{name}.{ext}" for name, exts in _TABLES.items() for ext in exts}
                         | {f"{name}_{field}.{ext}" for name, exts in _PER_FIELD.items() for ext in exts
                            for field in INSTRUCTION_FIELDS})
EPISODES = "episodes"  # episodes/<id>.png, one per timeline


def _is_file(path: Path) -> bool:
    return stat.S_ISREG(path.lstat().st_mode)


def _earlier_report(out: Path) -> list[Path]:
    """The files an earlier report left in ``out``; :class:`UsageError` for anything a report does not write."""
    found: list[Path] = []
    for entry in sorted(out.iterdir()):
        if entry.name in REPORT_FILES and _is_file(entry):
            found.append(entry)
        elif entry.name == EPISODES and entry.is_dir() and not entry.is_symlink():
            for png in sorted(entry.iterdir()):
                if png.suffix != ".png" or not _is_file(png):
                    raise UsageError(f"--output_path {out}: {png} is not a file a report writes; a report "
                                     "writes into a folder of its own -- choose another --output_path")
                found.append(png)
        else:
            raise UsageError(f"--output_path {out} holds {entry.name}, which a report does not write (not a "
                             "report folder); choose another --output_path")
    return found


def claim_report_folder(out: Path) -> None:
    """Make ``out`` ready for a fresh report: created if missing, an earlier report's files removed."""
    try:
        if out.exists() and not out.is_dir():
            raise UsageError(f"--output_path {out} is a file, not a folder; choose a folder path")
        if out.is_dir():
            for path in _earlier_report(out):
                path.unlink()
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:  # a name over 255 bytes, a file on the way (ENOTDIR), no permission
        raise UsageError(f"--output_path {out}: cannot be used as the report folder ({exc.strerror or exc})") \
            from None
