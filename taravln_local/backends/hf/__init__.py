"""The ``hf`` backend: transformers models in-process (``--model hf``), one module per concern.

The registry builds it through :func:`taravln_local.backends.hf.backend.create`; nothing here imports torch
or transformers until a model is loaded, so the package is cheap to import and to read.

    from taravln_local.backends.hf.backend import create
    backend = create({"llm": "tiny:qwen2"}, frozenset({"translate", "stl"}))

Modules: :mod:`.backend` (``HFBackend``: stages routed to the LLM / VLM), :mod:`.loading` (``--model_args``,
model names, configs, tokenizers, processors), :mod:`.weights` (which checkpoint files may load),
:mod:`.text` (``HFModel`` / ``TextModel``: batched generate), :mod:`.vision` (``VisionModel``: frames in),
:mod:`.prefix` (prompt prefixes prefilled once), :mod:`.kv_reserve` (a KV cache that grows in place),
:mod:`.oom` (out of memory: halve the batch, retry), :mod:`.guidance` (answers under a grammar, xgrammar).
"""
