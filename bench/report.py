"""What every bench script ends with: its figures as JSON beside the printed table.

The scripts run as ``python bench/<script>.py``, so this folder is on ``sys.path`` and they import it as
``from report import write_report``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any


def write_report(path: str | Path, data: Any, note: str = "") -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=2))
    print(f"wrote {path}{note}")
