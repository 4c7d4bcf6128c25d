"""How each row of a report decoded -- greedy, or its sampling values -- as a caption phrase.

Why in the caption: a sampled run and a greedy one are different experiments (the authors' published numbers
come from their clients' default sampling, docs/evaluator.md §5.3), and a table that puts them side by side
must say so. The values come from each run's written config (``temperature``, ``top_p``, ``top_k``,
``repetition_penalty``, ``sampling_seed`` for the navigator; the same with ``llm_`` for the translator and the
subtask list; a role without its own seed samples with the run's ``seed``), never from a preset's name.

    sampling_text(rows)
    # 'decoding: greedy'                                     every row alike: one phrase
    # 'decoding: Random: an action policy; T-araVLN: navigator temperature 0.7, top_p 0.8, seed 3,
    #  translator and subtask list greedy'                   rows differ: each row's own
"""

from __future__ import annotations

from typing import Any, Sequence

from taravln_local.report import names
from taravln_local.report.seed_rows import Row, SeedRow

GREEDY = "greedy"
#: the sampling knobs after temperature, in the order a caption names them
KNOBS = ("top_p", "top_k", "repetition_penalty")


def _number(value: object) -> str:
    return format(value, "g") if isinstance(value, float) else str(value)


def role_text(config: dict[str, Any], prefix: str, with_seed: bool = True) -> str:
    """One role's decoding: ``greedy`` or ``temperature 0.7, top_p 0.8, seed 3`` (``prefix``: "" or "llm_")."""
    temperature = config.get(f"{prefix}temperature")
    if not temperature:
        return GREEDY
    parts = [f"temperature {_number(temperature)}"]
    parts += [f"{k} {_number(config[prefix + k])}" for k in KNOBS if config.get(prefix + k) is not None]
    seed = config.get(f"{prefix}sampling_seed", config.get("seed"))
    if with_seed and seed is not None:
        parts.append(f"seed {seed}")
    return ", ".join(parts)


def row_text(row: Row) -> str:
    """A row's decoding in words; a folded row's seeds are its repeats' (named elsewhere in the caption)."""
    if names.is_policy(row.model_config):
        return "an action policy (no decoding)"
    config = row.model_config.to_json()
    folded = isinstance(row, SeedRow)
    navigator, language = role_text(config, "", not folded), role_text(config, "llm_", not folded)
    text = f"sampling {navigator}" if navigator == language and navigator != GREEDY else navigator
    if navigator != language:
        text = f"navigator {navigator}, translator and subtask list {language}"
    sampled = GREEDY != navigator or GREEDY != language
    return f"{text} (each repeat with its own seed)" if folded and sampled else text


def sampling_text(rows: Sequence[Row]) -> str:
    """``decoding: ...`` once when every row decoded alike, else each row's, by name."""
    texts = [row_text(r) for r in rows]
    if len(set(texts)) == 1:
        return f"decoding: {texts[0]}"
    return "decoding: " + "; ".join(f"{r.name}: {t}" for r, t in zip(rows, texts))
