"""Read one JSON file of an output folder (``results.json``, ``run_config.json``) as untrusted input.

An output folder can be copied, hand-edited or planted: ``results.json`` may be a FIFO (a plain read waits
forever), a link to ``/dev/zero`` (a plain read fills memory), 100,000 nested ``[`` (``json.loads`` raises
``RecursionError``, which nothing expects), an integer of 5,000 digits (``json.loads`` raises a bare ``ValueError``:
Python's limit on integer string conversion), or not UTF-8. Every reader of those files goes through
:func:`read_json_file`, which opens only regular files (:func:`~taravln_local.data.safe_files.read_regular`:
never blocks, reads at most ``limit`` bytes) and turns each of these into one :class:`JsonFileError` line.

    data = read_json_file(layout.results)          # FileNotFoundError when absent; JsonFileError otherwise
"""

from __future__ import annotations

import json
from pathlib import Path

from taravln_local.data.safe_files import read_regular

#: results.json of the 1,560 A2A episodes is some 100 KiB (each aborted episode adds a line); far beyond any real one
MAX_FOLDER_JSON_BYTES = 64 << 20


class JsonFileError(ValueError):
    """A folder's JSON file that cannot be read: ``str()`` is the one-line reason (no path: the caller names it)."""


def read_json_file(path: Path, limit: int = MAX_FOLDER_JSON_BYTES) -> object:
    """The parsed JSON of ``path``; ``FileNotFoundError`` when it does not exist, else :class:`JsonFileError`."""
    try:
        raw = read_regular(Path(path), limit)
    except FileNotFoundError:
        raise
    except OSError as exc:  # safe_files.Refused (a FIFO, a device, too big) or an unreadable file
        raise JsonFileError(str(exc) if not exc.strerror else exc.strerror) from None
    try:
        return json.loads(raw.decode("utf-8"))
    except UnicodeDecodeError:
        raise JsonFileError("not UTF-8") from None
    except json.JSONDecodeError as exc:
        raise JsonFileError(str(exc)) from None  # "Expecting ... line 1 column 2"
    except RecursionError:
        raise JsonFileError("nested too deeply to be a file we wrote") from None
    except ValueError as exc:  # an integer of more digits than Python converts (4,300): no file we wrote
        raise JsonFileError(f"a number too long to read ({str(exc).split(':')[0]})") from None
