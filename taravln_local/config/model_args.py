"""What ``--model`` and ``--model_args`` say, readable without importing a backend.

The backends build from these, ``identity`` hashes them, and ``report`` names runs by them; keeping them
here lets ``report/`` read a run's config without depending on ``backends/``.

    parse_model_args("llm=qwen2.5-7b-instruct,vlm=qwen2.5-vl-7b-instruct")
    # {'llm': 'qwen2.5-7b-instruct', 'vlm': 'qwen2.5-vl-7b-instruct'}
    "random" in POLICIES   # True: an action policy, no language model behind it
"""

from __future__ import annotations

from taravln_local.errors import BackendError
from taravln_local.config.ranges import shown

#: the paper's action baselines: ``--model`` values with no language model behind them
POLICIES = ("random", "fixed")


def parse_model_args(text: str | None) -> dict[str, str]:
    """``"llm=a,vlm=b,dtype=bfloat16"`` -> dict. Values may not contain commas; a bare key, an empty key or a
    key given twice (``vlm=a,vlm=b``: the last one would win unseen) is an error."""
    out: dict[str, str] = {}
    if not text:
        return out
    for item in text.split(","):
        item = item.strip()
        if not item:
            continue
        if "=" not in item:
            raise BackendError(f"model_args item {item!r} is not key=value")
        key, value = item.split("=", 1)
        key = key.strip()
        if not key:
            raise BackendError(f"model_args item {item!r} has an empty key")
        if key in out:
            # the values are not shown: one of them may be a credential the secret check has not seen yet
            raise BackendError(f"model_args key {shown(key)} is given twice; give each key once")
        out[key] = value.strip()
    return out
