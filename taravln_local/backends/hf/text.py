"""A causal LM in-process (translator and STL roles), plus the batched-generation core both HF models share.

One ``chat`` call is one ``model.generate`` call (or one per chunk when a ``batch_size`` cap is set, or
smaller ones after running out of memory: ``oom.py``): prompts are left-padded with an attention mask,
greedy when ``temperature == 0``, else sampled with one generator per row seeded from the request
(``sampling.py``: the answer never depends on the batch), and only the new tokens are decoded. ``<think>…</think>`` reasoning
(DeepSeek-R1 distills, Qwen3) is stripped from the returned text; the raw decode stays in
``Generation.extra["raw"]``.

    model = TextModel(resolve_source("tiny:qwen2"), LoadOptions.from_args({}))
    [gen] = model.chat([conversation], GenerationConfig(max_new_tokens=64))
    gen.text, gen.prompt_tokens, gen.completion_tokens, gen.extra["raw"]

``VisionModel`` (``vision.py``) subclasses :class:`HFModel` and only changes how a batch is encoded.
"""

from __future__ import annotations

import copy
import logging
import time
import warnings
from typing import TYPE_CHECKING, Any

from taravln_local.backends.base import Generation, GenerationConfig
from taravln_local.backends.first_requests import RequestCapture, request_meta
from taravln_local.backends.hf.guidance import GrammarGuide
from taravln_local.backends.hf.loading import LoadOptions, ModelSource, load_tokenizer, model_kwargs
from taravln_local.backends.hf.oom import OOMBackoff
from taravln_local.backends.hf.kv_reserve import reserved_cache
from taravln_local.backends.hf.prefix import PrefixCache, ReusePlan, cache_kwarg, common_prefix
from taravln_local.backends.hf.sampling import row_sampler
from taravln_local.backends.hf.weights import load_weights
from taravln_local.messages import Conversation, fold_system_turn
from taravln_local.reasoning import strip_think
from taravln_local.stages import DECIDE

if TYPE_CHECKING:  # annotations only: torch and transformers load when a model does
    import torch
    from transformers import BatchEncoding, LogitsProcessor

log = logging.getLogger(__name__)

#: stages whose prompts repeat from call to call up to their frame (each episode's next step): their row
#: prefixes are cached (``prefix.py``); every other stage reuses its shared system turn only
ROW_PREFIX_STAGES = frozenset({DECIDE})


def _first_token_clock() -> LogitsProcessor:
    """A logits processor that only reads the clock: its first call comes right after the prefill
    forward pass, so it splits one ``generate`` into prefill (time to first token) and decode."""
    import torch
    from transformers import LogitsProcessor

    class FirstTokenClock(LogitsProcessor):
        def __init__(self) -> None:
            self.first: float | None = None

        def __call__(self, input_ids: torch.Tensor, scores: torch.Tensor) -> torch.Tensor:
            if self.first is None:
                if scores.is_cuda:
                    torch.cuda.synchronize()
                self.first = time.perf_counter()
            return scores

    return FirstTokenClock()


def _as_list(value: Any) -> list[int]:
    if value is None:
        return []
    return [int(v) for v in value] if isinstance(value, (list, tuple)) else [int(value)]


class HFModel:
    """Shared by text and vision models: chunking, one ``generate`` per chunk, decoding and token counts."""

    kind = "text"

    def __init__(self, src: ModelSource, opts: LoadOptions):
        self.src, self.opts = src, opts
        self.model: Any = None
        self.tokenizer: Any = None
        self.load_s = 0.0
        self._guide: GrammarGuide | None = None
        self.prefix_cache: PrefixCache | None = None  # built by the subclass once the model is loaded
        self._prefix_ids: dict[str, list[int]] = {}
        self._reuse_checked = False
        # the batch size this model settled on after running out of memory; its prefixes go first
        self.backoff = OOMBackoff(src.name, release=self._release_prefixes)
        self.request_capture = RequestCapture()  # a stage's first request, when a run asks (first_requests.py)

    def _release_prefixes(self) -> None:
        if self.prefix_cache is not None:
            self.prefix_cache.release_rows()

    @property
    def guide(self) -> GrammarGuide:
        """Grammar-constrained decoding for this model (``--guided on``), built on first use."""
        if self._guide is None:
            width = self.model.get_output_embeddings().weight.shape[0]  # the logits' width, padding included
            self._guide = GrammarGuide(self.tokenizer, width, self.stop_ids())
        return self._guide

    # -- to be provided by subclasses ---------------------------------------------------------------
    def encode(self, conversations: list[Conversation]) -> tuple[BatchEncoding, list[dict[str, Any]]]:
        """Batch inputs for ``generate`` plus one ``extra`` dict per conversation."""
        raise NotImplementedError

    # -- the batched generation core ------------------------------------------------------------------
    def template_kwargs(self) -> dict[str, Any]:
        """Chat-template variables from the model card (e.g. ``enable_thinking`` for Qwen3)."""
        value = self.src.quirk("enable_thinking")
        return {} if value is None else {"enable_thinking": bool(value)}

    def stop_ids(self) -> set[int]:
        ids = set(_as_list(getattr(self.model.generation_config, "eos_token_id", None)))
        ids.update(_as_list(self.tokenizer.eos_token_id))
        ids.update(_as_list(self.tokenizer.pad_token_id))
        return ids

    def generation_config(self, gen: GenerationConfig):
        """The checkpoint's generation config with our decoding settings on top. Always the greedy loop:
        sampling is the row sampler's (``sampling.py``), so transformers' own warpers stay off. Clearing
        the sampling knobs also keeps transformers from warning that they are ignored."""
        cfg = copy.deepcopy(self.model.generation_config)
        cfg.max_new_tokens = gen.max_new_tokens
        cfg.pad_token_id = self.tokenizer.pad_token_id
        cfg.do_sample, cfg.temperature, cfg.top_p, cfg.top_k = False, None, None, None
        if gen.repetition_penalty is not None:  # unset: the checkpoint's, as greedy runs always had
            cfg.repetition_penalty = gen.repetition_penalty
        return cfg

    def input_device(self):
        return self.model.get_input_embeddings().weight.device

    def input_dtype(self):
        """Floating inputs (pixel values) are cast to this; None leaves them alone (token ids only)."""
        return None

    # -- what the model saw (first_requests.json) --------------------------------------------------------
    def request_entry(self, inputs: BatchEncoding, extra: dict[str, Any]) -> dict[str, Any]:
        """The batch's first row as the model got it: its token ids without the left padding, their text."""
        ids = inputs["input_ids"][0]
        mask = inputs.get("attention_mask")
        row = (ids[mask[0].bool()] if mask is not None else ids).tolist()
        return {"form": "tokens", "backend": "hf", "model": self.src.name, "prompt_tokens": len(row),
                "token_ids": row, "text": self.tokenizer.decode(row, skip_special_tokens=False),
                **self.request_facts(extra)}

    def request_facts(self, extra: dict[str, Any]) -> dict[str, Any]:
        """What else a first request records (a VLM: its pixel budget and the frame's visual tokens)."""
        return {}

    # -- prefix reuse (prefix.py) --------------------------------------------------------------------
    def render(self, conv: Conversation) -> str:
        """The conversation as the model's chat template writes it, generation prompt included."""
        raise NotImplementedError

    def shared_prefix(self, system: str) -> list[int]:
        """The tokens every prompt with this system turn starts with: where two renderings that differ
        only in the user turn part ways (template and system text, whatever the model's chat format)."""
        if system not in self._prefix_ids:
            a, b = (self.tokenizer(self.render(Conversation(system=system, user=u)), add_special_tokens=False)
                    ["input_ids"] for u in ("\u2460", "\u2461"))
            self._prefix_ids[system] = a[:common_prefix(a, b)]
        return self._prefix_ids[system]

    def reuse_inputs(self, inputs: BatchEncoding, plan: ReusePlan) -> dict[str, Any]:
        """Inputs besides ids and mask that the reused layout needs (vision models: pixels, positions)."""
        return {}

    def row_prefix_end(self, row: list[int]) -> int | None:
        """How much of one prompt may be cached as its own prefix for later calls (vision models: up to
        the frame); None: only the shared system turn is worth keeping (every translation is new)."""
        return None

    def text_positions(self, ids: torch.Tensor) -> torch.Tensor | None:
        """Position ids for text-only rows ``ids`` (a row prefix being built); None: the model's own."""
        return None

    def reuse_plan(self, conversations: list[Conversation], inputs: BatchEncoding,
                   reserve: int = 0) -> ReusePlan | None:
        """The encoded batch laid out to reuse its shared prefix's KV cache; None: prefill everything."""
        systems = {c.system for c in conversations}
        if self.prefix_cache is None or not self.prefix_cache.enabled or len(systems) != 1:
            return None
        ids, mask = inputs["input_ids"], inputs["attention_mask"]
        rows = [ids[i][mask[i] == 1].tolist() for i in range(ids.shape[0])]
        # a row prefix only where later calls repeat it (a navigator's next steps); a translation that sees its
        # frame is asked once per episode: its system turn is shared, the rest is not worth keeping
        ends = [self.row_prefix_end(r) if c.meta.get("stage") in ROW_PREFIX_STAGES else None
                for r, c in zip(rows, conversations)]
        plan = self.prefix_cache.plan(rows, self.shared_prefix(systems.pop()), self.tokenizer.pad_token_id,
                                      reserve=reserve, row_ends=ends, positions=self.text_positions)
        if plan is not None:
            plan.extra_inputs = self.reuse_inputs(inputs, plan)
        return plan

    def chat(self, conversations: list[Conversation], gen: GenerationConfig) -> list[Generation]:
        cap = self.opts.batch_size or len(conversations) or 1
        return self.backoff.answer(conversations, cap, lambda chunk: self._chat_chunk(chunk, gen))

    def _chat_chunk(self, conversations: list[Conversation], gen: GenerationConfig) -> list[Generation]:
        t0 = time.perf_counter()
        inputs, extras = self.encode(conversations)
        ok = [i for i, e in enumerate(extras) if "error" not in e]
        if ok:
            self.request_capture.offer(lambda: {**request_meta(conversations[ok[0]]),
                                                **self.request_entry(inputs, extras[ok[0]])})
        results: list[Generation | None] = [None] * len(conversations)
        for i, e in enumerate(extras):
            if "error" in e:
                results[i] = Generation(text="", error=e.pop("error"), extra=e)
        whole = ok and len(ok) == len(conversations)
        plan = self.reuse_plan(conversations, inputs, gen.max_new_tokens) if whole else None
        if ok:
            if plan is not None and not self._reuse_checked:
                plan = self._check_reuse(conversations, inputs, plan, gen)
            seeds = [gen.request_seed(conversations[i].meta) for i in ok] if gen.sampled else None
            new, prompt_tokens, timing = self._generate(inputs, plan, gen, seeds)
            stops = self.stop_ids()
            for row, i in enumerate(ok):
                results[i] = self._finish(new[row], int(prompt_tokens[row]), stops, gen, extras[i])
                if seeds is not None:
                    results[i].extra["sample_seed"] = seeds[row]
                results[i].extra["timing"] = timing  # one dict per batch: the profiler counts it once
                if plan is not None:
                    results[i].extra["prefix_cached_tokens"] = plan.cached_per_row[row]
        latency = (time.perf_counter() - t0) / len(conversations)
        for g in results:
            g.latency_s = latency
            g.extra["latency_amortized"] = True  # the batch's wall shared out, not a request's own latency
            g.extra["batch_size"] = len(conversations)
            if gen.answer_format is not None:
                g.extra["guided"] = True
        return results  # type: ignore[return-value]

    def _generate(self, inputs: BatchEncoding, plan: ReusePlan | None, gen: GenerationConfig,
                  seeds: list[int] | None = None):
        """One ``generate``: (new token ids per row, prompt tokens per row, the prefill/decode timing);
        ``seeds``: one per row when sampling."""
        import torch

        dtype, device = self.input_dtype(), self.input_device()
        if plan is None:
            batch = inputs.to(device=device, **({"dtype": dtype} if dtype is not None else {}))
            own = reserved_cache(self.model, gen.max_new_tokens)  # grows in place (kv_reserve.py)
            reuse: dict[str, Any] = {} if own is None else {cache_kwarg(self.model): own}
        else:
            batch = {"input_ids": plan.input_ids, "attention_mask": plan.attention_mask, **plan.extra_inputs}
            batch = {k: v.to(device=device, dtype=dtype) if dtype is not None and v.is_floating_point()
                     else v.to(device) for k, v in batch.items()}
            reuse = {cache_kwarg(self.model): plan.cache}
        if gen.seed is not None:
            torch.manual_seed(gen.seed)
        clock = _first_token_clock()
        processors = [clock, *self.guide.processors(gen)]
        if seeds is not None:  # last: it samples from what the grammar left
            processors.append(row_sampler(gen, seeds))
        t_generate = time.perf_counter()
        with torch.inference_mode(), warnings.catch_warnings():
            # bitsandbytes 8-bit on CPU warns at every matmul that it casts inputs to float16.
            warnings.filterwarnings("ignore", message=r"MatMul8bitLt: inputs will be cast")
            sequences = self.model.generate(**batch, generation_config=self.generation_config(gen),
                                            logits_processor=processors, **reuse)
        if sequences.is_cuda:
            torch.cuda.synchronize()
        t_end = time.perf_counter()
        first = clock.first or t_end
        new = sequences[:, batch["input_ids"].shape[1]:].tolist()
        # Building new row prefixes (prefix.py) is prefill work too, done just before generate.
        built_s, built = (plan.build_s, plan.built_tokens) if plan is not None else (0.0, 0)
        return new, batch["attention_mask"].sum(dim=1).tolist(), {"prefill_s": first - t_generate + built_s,
                                                                   "decode_s": t_end - first, "built_tokens": built}

    def select_rows(self, inputs: BatchEncoding, rows: list[int]) -> BatchEncoding:
        """The encoded batch restricted to some of its rows (vision models also slice their pixels)."""
        n = inputs["input_ids"].shape[0]
        return inputs.__class__({k: v[rows] if getattr(v, "shape", None) and v.shape[0] == n else v
                                 for k, v in inputs.items()})

    def _check_reuse(self, conversations: list[Conversation], inputs: BatchEncoding, plan: ReusePlan,
                     gen: GenerationConfig) -> ReusePlan | None:
        """Once per model: the shortest and the longest prompt of the first reused batch are answered with
        and without reuse (greedy, a few tokens, so padding sits between prefix and suffix). The same
        answers keep reuse on; a difference -- a transformers version that numbers positions otherwise --
        turns it off for this model, with a warning. Either way it costs nothing after."""
        import dataclasses

        lengths = inputs["attention_mask"].sum(dim=1).tolist()
        rows = sorted({lengths.index(min(lengths)), lengths.index(max(lengths))})
        try:
            sub = self.select_rows(inputs, rows)
        except ValueError:  # a batch we cannot split (not one frame per conversation): check a later one
            return None
        sub_plan = self.reuse_plan([conversations[i] for i in rows], sub, min(gen.max_new_tokens, 4))
        if sub_plan is None:
            self._reuse_checked = True
            return plan
        greedy = dataclasses.replace(gen, temperature=0.0, answer_format=None, max_new_tokens=min(gen.max_new_tokens, 4))
        same = self._generate(sub, sub_plan, greedy)[0] == self._generate(sub, None, greedy)[0]
        self._reuse_checked = True  # only once answered: out of memory here checks the smaller retry instead
        if same:
            return plan
        log.warning("hf: %s: prefix reuse changed a greedy answer with this transformers version; "
                    "turned off for this model (prefix_cache=off silences this)", self.src.name)
        self.prefix_cache.enabled = False
        return None

    def _finish(self, ids: list[int], prompt_tokens: int, stops: set[int], gen: GenerationConfig,
                extra: dict[str, Any]) -> Generation:
        end = next((k for k, t in enumerate(ids) if t in stops), None)
        # Completion tokens count what the model generated, its end-of-turn token included; the padding
        # that fills a finished row while the rest of the batch goes on is not counted.
        completion = ids if end is None else ids[: end + 1]
        raw = self.tokenizer.decode(completion, skip_special_tokens=True)
        extra = dict(extra, raw=raw, finish_reason="length" if end is None else "stop")
        return Generation(text=strip_think(raw), prompt_tokens=prompt_tokens,
                          completion_tokens=len(completion), extra=extra)

    # -- description ----------------------------------------------------------------------------------
    def describe(self) -> dict[str, Any]:
        m = self.model
        cfg = m.generation_config
        return {
            "name": self.src.name,
            "source": self.src.path,
            "gguf_file": self.src.gguf_file,
            "card": self.src.card_name(),
            "random_weights": self.src.random_weights,
            "model_class": type(m).__name__,
            "tokenizer_class": type(self.tokenizer).__name__,
            "dtype": str(m.dtype).removeprefix("torch."),
            "device": str(self.input_device()),
            "attn_implementation": getattr(m.config, "_attn_implementation", None),
            "parameters": sum(p.numel() for p in m.parameters()),
            "load_s": round(self.load_s, 3),
            "oom_batch_size": self.backoff.settled,  # None: never ran out of memory
            "grammar_compile_s": round(self._guide.compile_s, 3) if self._guide is not None else None,
            "chat_template_kwargs": self.template_kwargs(),
            "system_prompt": "in user turn" if self.src.quirk("system_prompt") == "avoid" else "system turn",
            "generation_defaults": {
                k: getattr(cfg, k, None)
                for k in ("do_sample", "temperature", "top_p", "top_k", "repetition_penalty", "eos_token_id")
            },
        }

    def close(self) -> None:
        self.model = None


class TextModel(HFModel):
    """``AutoModelForCausalLM`` + ``AutoTokenizer`` (safetensors folders, hub ids or GGUF files)."""

    kind = "text"

    def __init__(self, src: ModelSource, opts: LoadOptions):
        super().__init__(src, opts)
        from transformers import AutoModelForCausalLM

        t0 = time.perf_counter()
        self.tokenizer = load_tokenizer(src, opts)
        self.model = load_weights(AutoModelForCausalLM, src, model_kwargs(opts, src), opts.allow_pickle).eval()
        self.load_s = time.perf_counter() - t0
        self.prefix_cache = PrefixCache(self.model, enabled=opts.prefix_cache, row_budget_mb=opts.prefix_cache_mb)

    def messages(self, conv: Conversation) -> list[dict[str, str]]:
        """Plain-string messages; a card with ``system_prompt: avoid`` (DeepSeek-R1 distills, whose authors
        advise against system turns) gets the system text folded into the start of the user turn."""
        msgs = conv.to_text_messages()
        return fold_system_turn(msgs) if self.src.quirk("system_prompt") == "avoid" else msgs

    def render(self, conv: Conversation) -> str:
        return self.tokenizer.apply_chat_template(self.messages(conv), tokenize=False, add_generation_prompt=True,
                                                  **self.template_kwargs())

    def encode(self, conversations: list[Conversation]) -> tuple[BatchEncoding, list[dict[str, Any]]]:
        texts = [self.render(c) for c in conversations]
        # The chat template already holds every special token the model expects (BOS included).
        inputs = self.tokenizer(texts, return_tensors="pt", padding=True, add_special_tokens=False)
        return inputs, [{"visual_tokens": []} for _ in conversations]
