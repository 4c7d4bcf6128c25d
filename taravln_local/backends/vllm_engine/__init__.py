"""The ``vllm`` backend: vLLM's offline ``LLM`` engine in-process (``--model vllm``), one module per concern.

The registry builds it through :func:`taravln_local.backends.vllm_engine.inprocess.create`; nothing here imports
vllm (nor torch) until an engine is started, so the package is cheap to import and to read, also where vLLM
is not installed.

    from taravln_local.backends.vllm_engine.inprocess import create
    backend = create({"vlm": "tiny:qwen2.5-vl-hd32", "llm": "tiny:qwen2-hd32"}, frozenset({"translate", "stl", "decide"}))

Modules: :mod:`.inprocess` (``VllmBackend``: stages routed to the LLM / VLM engine), :mod:`.engine_options`
(``--model_args``, checked before anything loads), :mod:`.offline_engine` (``OfflineEngine``: one ``vllm.LLM``,
one ``generate`` per batch), :mod:`.request_params` (our ``GenerationConfig`` as vLLM ``SamplingParams``, grammars
included), :mod:`.request_metrics` (the engine's own per-request timings).
"""
