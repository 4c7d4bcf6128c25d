"""Grammar-constrained generation for the ``hf`` backend, with xgrammar (what vLLM and SGLang use).

A :class:`GrammarGuide` belongs to one loaded model: it builds xgrammar's tokenizer info once (the
model's logits width and its stop tokens), compiles each stage's grammar once (EBNF, ~0.02-1.5 s on a
CPU) and hands ``generate`` a fresh batched logits processor per call -- xgrammar's processors keep
per-sequence matchers and cannot be reused.

    guide = GrammarGuide(tokenizer, vocab_size=model.get_output_embeddings().weight.shape[0], stop_ids={2})
    model.generate(**inputs, logits_processor=guide.processors(generation_config))

Importing this module imports nothing heavy; xgrammar loads on the first guided call.
"""

from __future__ import annotations

import threading
from types import ModuleType
from typing import TYPE_CHECKING

from taravln_local.answer_grammar import AnswerFormat
from taravln_local.backends.base import BackendError, GenerationConfig

if TYPE_CHECKING:  # annotations only: xgrammar and transformers load when a guided answer is asked for
    import xgrammar
    from transformers import LogitsProcessor, PreTrainedTokenizerBase


class GrammarGuide:
    def __init__(self, tokenizer: PreTrainedTokenizerBase, vocab_size: int, stop_ids: set[int]):
        self.tokenizer, self.vocab_size, self.stop_ids = tokenizer, vocab_size, sorted(stop_ids)
        self._compiler: xgrammar.GrammarCompiler | None = None
        self._compiled: dict[str, xgrammar.CompiledGrammar] = {}
        self._lock = threading.Lock()
        self.compile_s = 0.0

    def _xgrammar(self) -> ModuleType:
        try:
            import xgrammar
        except ImportError as exc:
            raise BackendError("hf: --guided on needs xgrammar (pip install -e \".[guided]\")") from exc
        return xgrammar

    def compiled(self, answer_format: AnswerFormat) -> xgrammar.CompiledGrammar:
        """The compiled grammar of one answer format (cached by its EBNF text)."""
        import time

        ebnf = answer_format.ebnf()
        with self._lock:
            if ebnf not in self._compiled:
                xgr = self._xgrammar()
                t0 = time.perf_counter()
                if self._compiler is None:
                    info = xgr.TokenizerInfo.from_huggingface(self.tokenizer, vocab_size=self.vocab_size,
                                                              stop_token_ids=self.stop_ids)
                    self._compiler = xgr.GrammarCompiler(info)
                self._compiled[ebnf] = self._compiler.compile_grammar(ebnf)
                self.compile_s += time.perf_counter() - t0
            return self._compiled[ebnf]

    def processors(self, generation: GenerationConfig) -> list[LogitsProcessor]:
        """``logits_processor=`` for one ``generate`` call: [] when the answer is free."""
        if generation.answer_format is None:
            return []
        compiled = self.compiled(generation.answer_format)
        return [self._xgrammar().contrib.hf.LogitsProcessor(compiled)]
