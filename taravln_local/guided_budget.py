"""Whether a stage's answer grammar fits its token budget (``--guided on``).

A guided answer is valid by construction only if it is not cut: the grammar bounds free text in
characters (:mod:`taravln_local.answer_grammar`), the budget is in tokens, and a grammar-valid answer
longer than the budget is cut before its closing tag and fails to parse. The subtask-list grammar allows
six subtasks of three 80-character fields plus a 200-character thought, some 2,060 characters; a
fine-grained tokenizer can spend a token per character, so even the default 1,024-token budget may cut it.

The bound is conservative: one token per character of the grammar's longest answer (a byte-level tokenizer
spends at most that on ASCII text). A stage whose bound passes its budget is warned about once by the run
that sets it up, naming both numbers, and the printed table says it under the results.

    over_budget({"stl": 512, "decide": 256})   # {'stl': (2063, 512)}
    budget_line({"stl": (2063, 512)})          # 'guided answers can outgrow their token budget: stl ...'
"""

from __future__ import annotations

from taravln_local.answer_grammar import ANSWER_FORMATS, longest_chars
from taravln_local.stages import CHECK, DECIDE, REPAIR, STL, TRANSLATE

#: tokens per character of the grammar's longest answer that a budget must allow (the worst case for ASCII)
TOKENS_PER_CHAR = 1
_FLAG = {TRANSLATE: "--llm_gen_kwargs", STL: "--llm_gen_kwargs", DECIDE: "--gen_kwargs", REPAIR: "--gen_kwargs",
         CHECK: "--gen_kwargs"}


def grammar_tokens(stage: str) -> int:
    """The conservative token bound of ``stage``'s longest grammar-valid answer."""
    return longest_chars(ANSWER_FORMATS[stage].grammar) * TOKENS_PER_CHAR


def stage_budgets(max_new_tokens: int, llm_max_new_tokens: int) -> dict[str, int]:
    """Each stage's budget from the two roles' budgets (translate and stl share the language model's; IMAC's
    repair and check, VLM calls, the navigator's)."""
    return {TRANSLATE: llm_max_new_tokens, STL: llm_max_new_tokens, DECIDE: max_new_tokens,
            REPAIR: max_new_tokens, CHECK: max_new_tokens}


def over_budget(budgets: dict[str, int]) -> dict[str, tuple[int, int]]:
    """The stages whose grammar allows more tokens than their budget: stage -> (grammar bound, budget)."""
    out = {}
    for stage, budget in budgets.items():
        bound = grammar_tokens(stage)
        if bound > budget:
            out[stage] = (bound, budget)
    return out


def budget_line(over: dict[str, tuple[int, int]]) -> str:
    """One line for the printed table (and the run's warnings) naming each stage's two numbers."""
    parts = [f"{stage} grammar allows up to {bound:,} tokens, budget {budget:,} ({_FLAG[stage]} max_new_tokens)"
             for stage, (bound, budget) in over.items()]
    return "guided answers can outgrow their token budget and be cut: " + "; ".join(parts)
