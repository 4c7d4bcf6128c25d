"""Sampling in ``generate`` with one random stream per row, so a row's answer never depends on its batch.

Why not ``generate(do_sample=True)``: it draws every row's next token from torch's one global generator,
so what row 3 draws depends on how many rows came before it, on the batch size, on a resume or on the
data-parallel rank (the batch-size trap lm-evaluation-harness #3357 reports for greedy numerics, made
certain). Here ``generate`` stays in its greedy loop and :func:`row_sampler`, the last logits processor,
does the sampling: it applies transformers' own temperature, top-k and top-p warpers (the same semantics
as ``do_sample=True``), draws one uniform per row from that row's CPU ``torch.Generator`` (seeded with the
request's seed, :mod:`taravln_local.backends.sample_seeds`), picks the token by inverse CDF, and returns scores that
are 0 at that token and -inf elsewhere, which the greedy argmax then takes. The CPU generators make the
draws the same on CPU and GPU; a finished row's later draws go to padding and touch no other row.

    processors = [clock, *guide.processors(gen), row_sampler(gen, [seed_of_row0, seed_of_row1])]
    model.generate(**batch, generation_config=greedy_cfg, logits_processor=processors)

The processor's ``settings`` are what it samples with (tests read them; ``first_requests.json`` records them).

A temperature divides float32 logits: below ~1e-37 they overflow to infinity and every answer becomes the last
vocabulary id. ``--gen_kwargs`` refuses temperatures below :data:`~taravln_local.config.gen_kwargs.MIN_TEMPERATURE`
(0.01, where vLLM clamps; ``temperature=0`` is greedy) before a run starts, and this sampler refuses them too,
for a caller that builds a ``GenerationConfig`` by hand: a wrong answer is never drawn quietly.
"""

from __future__ import annotations

import math
from typing import Any

from taravln_local.backends.base import GenerationConfig
from taravln_local.config.gen_kwargs import MAX_TEMPERATURE, MIN_TEMPERATURE


def sampling_settings(gen: GenerationConfig) -> dict[str, float | int | None]:
    """The knobs the row sampler applies (repetition_penalty is the generation config's: it applies greedy too)."""
    return {"temperature": gen.temperature, "top_k": gen.top_k or 0, "top_p": gen.top_p,
            "repetition_penalty": gen.repetition_penalty}


def row_sampler(gen: GenerationConfig, seeds: list[int]) -> Any:
    """A logits processor sampling row ``i`` with a generator seeded ``seeds[i]`` (see the module docstring)."""
    import torch
    from transformers import LogitsProcessor, TemperatureLogitsWarper, TopKLogitsWarper, TopPLogitsWarper

    if not (math.isfinite(gen.temperature) and MIN_TEMPERATURE <= gen.temperature <= MAX_TEMPERATURE):
        raise ValueError(f"row sampler: temperature {gen.temperature!r} is outside [{MIN_TEMPERATURE}, "
                         f"{MAX_TEMPERATURE}] (float32 logits overflow below it); 0 is greedy")
    warpers: list[Any] = [TemperatureLogitsWarper(gen.temperature)]
    if gen.top_k:
        warpers.append(TopKLogitsWarper(top_k=gen.top_k))
    if gen.top_p < 1.0:
        warpers.append(TopPLogitsWarper(top_p=gen.top_p))

    class RowSampler(LogitsProcessor):
        def __init__(self) -> None:
            self.settings = sampling_settings(gen)
            self.seeds = list(seeds)
            self.generators = [torch.Generator().manual_seed(s) for s in seeds]

        def __call__(self, input_ids: Any, scores: Any) -> Any:
            if scores.shape[0] != len(self.generators):
                raise ValueError(f"row sampler: {scores.shape[0]} rows, {len(self.generators)} seeds")
            for warp in warpers:
                scores = warp(input_ids, scores)
            cdf = torch.softmax(scores.double(), dim=-1).cumsum(dim=-1)
            draws = torch.stack([torch.rand((), generator=g, dtype=torch.float64) for g in self.generators])
            target = (draws.to(cdf.device) * cdf[:, -1]).unsqueeze(-1)
            # the first token whose cumulative probability passes the draw: never one of probability 0
            choice = torch.searchsorted(cdf, target, right=True).clamp(max=scores.shape[-1] - 1)
            out = torch.full_like(scores, float("-inf"))
            return out.scatter_(1, choice, 0.0)

    return RowSampler()
