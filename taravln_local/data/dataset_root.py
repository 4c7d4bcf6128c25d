"""``--dataset`` to a folder: a path in the authors' layout, or ``demo`` for the bundled synthetic set.

It sits above both :mod:`.load` and :mod:`.demo` (the demo set is built with the loader's checks), so
neither of them imports the other's caller.

    >>> resolve_dataset_root("demo")            # builds the demo set once, then reuses the cache
    PosixPath('/root/.cache/taravln_local/demo-v2')
"""

from __future__ import annotations

from pathlib import Path

from taravln_local.data.demo import ensure_demo_dataset
from taravln_local.data.load import discover_episodes

DEMO = "demo"


def resolve_dataset_root(dataset: str | Path, cache_dir: Path | None = None) -> Path:
    """Absolute dataset folder; raises ``UsageError`` (one line) when it holds no episode folder."""
    if str(dataset) == DEMO:
        return ensure_demo_dataset(cache_dir).resolve()
    root = Path(dataset).expanduser()
    discover_episodes(root)  # raises UsageError with the one-line reason
    return root.resolve()
