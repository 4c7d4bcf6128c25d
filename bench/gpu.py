"""GPU throughput with no downloaded weights: random-weight models with the *real* architectures of
Qwen2.5-VL-7B-Instruct (navigator) and Qwen2.5-7B-Instruct (translator), built from the configs in
``bench/configs/`` -- compute does not depend on weight values -- in bf16 on one GPU.

Measures, each at batch 1/8/32/64 with fixed answer lengths (``min_new_tokens = max_new_tokens``):
decisions/s (a decision prompt with one 640x360 frame, thought + action + state answer) and
translations/s (a translation prompt, prefix reuse on and off), plus the bf16 matmul ceiling. Projects the
full A2A (~234k decisions at the authors' horizon) from the best decision rate. Prints one table, writes
JSON, keeps to ``--budget_s`` and says what it skipped. ``--smoke`` runs the same code with shrunken
configs on a CPU (the test suite does, to keep the script working without a GPU).

    bash bench/gpu.sh                     # on an H100/H200-class machine
    python bench/gpu.py --smoke           # anywhere, seconds
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

import torch

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))  # run from a checkout without installing

from ceiling import matmul_flops  # noqa: E402  (bench/ is on sys.path when this script runs)
from report import write_report  # noqa: E402

from taravln_local.backends.hf.kv_reserve import reserved_cache  # noqa: E402
from taravln_local.backends.hf.prefix import PrefixCache, cache_kwarg  # noqa: E402
from taravln_local.backends.hf.vision import frame_start, mrope_reuse_inputs, mrope_text_positions  # noqa: E402

A2A_DECISIONS = 234_000  # ~1,560 episodes at the authors' horizon (design estimate, see bench/README.md)
SHRINK_TEXT = {"hidden_size": 64, "intermediate_size": 128, "num_hidden_layers": 2, "num_attention_heads": 4,
               "num_key_value_heads": 2, "vocab_size": 152064}
SHRINK_VISION = {"depth": 2, "hidden_size": 32, "intermediate_size": 64, "num_heads": 2, "out_hidden_size": 64,
                 "fullatt_block_indexes": [1]}


def load_config(name: str, smoke: bool):
    from transformers import AutoConfig

    data = json.loads((HERE / "configs" / f"{name}.json").read_text())
    if smoke:
        data.update(SHRINK_TEXT)
        if "vision_config" in data:
            data["vision_config"].update(SHRINK_VISION)
            data["rope_scaling"] = {"type": "mrope", "mrope_section": [2, 3, 3]}
    model_type = data.pop("model_type")
    return AutoConfig.for_model(model_type, **data)


def build(config, device: str, dtype: torch.dtype):
    from transformers import AutoModelForCausalLM, AutoModelForImageTextToText

    cls = AutoModelForImageTextToText if hasattr(config, "vision_config") else AutoModelForCausalLM
    torch.manual_seed(0)
    with torch.device(device):
        model = cls.from_config(config, dtype=dtype)
    return model.eval()


def timed(fn, reps: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(reps):
        if torch.cuda.is_available():
            torch.cuda.synchronize()
        t0 = time.perf_counter()
        fn()
        if torch.cuda.is_available():
            torch.cuda.synchronize()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def decision_inputs(model, config, batch: int, text_tokens: int, shared_tokens: int, grid_hw: tuple[int, int],
                    device: str):
    """One frame per row: text, <vision_start>, image pads, <vision_end>, text -- as the processor lays it out.
    The first ``shared_tokens`` are the same in every row (the system turn); the rest of the text before
    the frame is each row's own (its episode's subtask list)."""
    h, w = grid_hw
    n_image = h * w // 4
    gen = torch.Generator().manual_seed(1)
    text = torch.randint(1000, 100_000, (batch, text_tokens), generator=gen)
    text[:, :shared_tokens] = text[0, :shared_tokens].clone()
    image = torch.full((batch, n_image), config.image_token_id)
    ids = torch.cat([text[:, : text_tokens - 8], torch.full((batch, 1), config.vision_start_token_id), image,
                     torch.full((batch, 1), config.vision_end_token_id), text[:, text_tokens - 8:]], dim=1)
    patch = config.vision_config.in_chans * config.vision_config.temporal_patch_size * config.vision_config.patch_size ** 2
    inputs = {"input_ids": ids, "attention_mask": torch.ones_like(ids),
              "pixel_values": torch.randn(batch * h * w, patch, generator=gen).to(model.dtype),
              "image_grid_thw": torch.tensor([[1, h, w]] * batch)}
    import inspect

    if "mm_token_type_ids" in inspect.signature(type(model).forward).parameters:  # newer transformers 5.x
        inputs["mm_token_type_ids"] = (ids == config.image_token_id).int()
    return {k: v.to(device) for k, v in inputs.items()}, n_image


def generate(model, inputs: dict, new_tokens: int, **extra):
    """One ``generate`` as the hf backend runs it: its KV cache grows in place (backends/hf/kv_reserve.py)."""
    if not extra:
        own = reserved_cache(model, new_tokens)
        extra = {} if own is None else {cache_kwarg(model): own}
    with torch.inference_mode():
        return model.generate(**inputs, max_new_tokens=new_tokens, min_new_tokens=new_tokens, do_sample=False,
                              pad_token_id=0, **extra)


def reused_decision(model, cache: PrefixCache, inputs: dict, shared: list[int], new_tokens: int):
    """A decision batch with prefix reuse, as the hf backend lays it out: each row's prompt up to its
    frame comes from the cache (built on the first call, hit afterwards), only the frame and the
    assistant header are prefilled."""
    rows = inputs["input_ids"].tolist()
    ends = [frame_start(model, row) for row in rows]
    plan = cache.plan(rows, shared, 0, reserve=new_tokens, row_ends=ends,
                      positions=lambda ids: mrope_text_positions(model, ids))
    device = inputs["input_ids"].device
    plan.input_ids, plan.attention_mask = plan.input_ids.to(device), plan.attention_mask.to(device)
    extra = mrope_reuse_inputs(model, inputs, plan)
    return generate(model, {"input_ids": plan.input_ids, "attention_mask": plan.attention_mask, **extra},
                    new_tokens, **{cache_kwarg(model): plan.cache})


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--batch_sizes", default="1,8,32,64")
    ap.add_argument("--decision_text_tokens", type=int, default=800, help="system turn + subtask list")
    ap.add_argument("--decision_shared_tokens", type=int, default=600, help="the system turn, the same in every row")
    ap.add_argument("--decision_new_tokens", type=int, default=48, help="thought + action + state")
    ap.add_argument("--translation_prompt_tokens", type=int, default=900)
    ap.add_argument("--translation_shared_tokens", type=int, default=850, help="the system turn, reused")
    ap.add_argument("--translation_new_tokens", type=int, default=96)
    ap.add_argument("--reps", type=int, default=2)
    ap.add_argument("--budget_s", type=float, default=420.0)
    ap.add_argument("--smoke", action="store_true", help="shrunken configs on CPU, to check the script")
    ap.add_argument("--out", default=os.path.join(os.environ.get("OUT", str(HERE / "out")), "gpu.json"))
    args = ap.parse_args()
    t_start = time.perf_counter()
    device = "cuda" if torch.cuda.is_available() and not args.smoke else "cpu"
    if device == "cpu" and not args.smoke:
        sys.exit("bench/gpu.py: no CUDA device (use --smoke to check the script on a CPU)")
    dtype = torch.bfloat16 if device == "cuda" else torch.float32
    batches = [int(b) for b in args.batch_sizes.split(",")]
    if args.smoke:
        batches, args.decision_new_tokens = batches[:2], 4
        args.decision_text_tokens, args.decision_shared_tokens = 60, 20
        args.translation_prompt_tokens, args.translation_shared_tokens, args.translation_new_tokens = 60, 40, 4
    report: dict = {"device": torch.cuda.get_device_name(0) if device == "cuda" else "cpu", "dtype": str(dtype),
                    "torch": torch.__version__, "smoke": args.smoke, "skipped": [], "decide": [], "translate": []}
    import transformers

    report["transformers"] = transformers.__version__
    report["ceiling_tflops"] = matmul_flops(dtype, device, 512 if args.smoke else 8192) / 1e12

    def over_budget(what: str) -> bool:
        if time.perf_counter() - t_start > args.budget_s:
            report["skipped"].append(f"{what}: past --budget_s {args.budget_s:.0f}")
            return True
        return False

    # --- decisions: the navigator architecture ------------------------------------------------------------
    vlm_cfg = load_config("qwen2.5-vl-7b-instruct", args.smoke)
    vlm = build(vlm_cfg, device, dtype)
    report["vlm_parameters"] = sum(p.numel() for p in vlm.parameters())
    vlm_cache = PrefixCache(vlm, enabled=True, row_budget_mb=65536)  # every row of the largest batch stays
    for bs in batches:
        for reuse in (False, True):
            if over_budget(f"decide batch {bs} reuse {reuse}"):
                continue
            try:
                inputs, n_image = decision_inputs(vlm, vlm_cfg, bs, args.decision_text_tokens,
                                                  args.decision_shared_tokens, (26, 46), device)
                shared = inputs["input_ids"][0, :args.decision_shared_tokens].tolist()
                if reuse:  # timed() warms up first: the rows' prefixes are built, then hit (steady state)
                    def run(m=vlm, inputs=inputs, shared=shared):
                        reused_decision(m, vlm_cache, inputs, shared, args.decision_new_tokens)
                else:
                    def run(m=vlm, inputs=inputs):
                        generate(m, inputs, args.decision_new_tokens)
                wall = timed(run, args.reps)
                report["decide"].append({"batch": bs, "prefix_reuse": reuse, "wall_s": wall,
                                         "decisions_per_s": bs / wall, "prompt_tokens": inputs["input_ids"].shape[1],
                                         "image_tokens": n_image})
            except torch.OutOfMemoryError:
                report["skipped"].append(f"decide batch {bs} reuse {reuse}: out of memory")
                torch.cuda.empty_cache()
    report["decide_prefix_cache"] = vlm_cache.describe()
    del vlm
    if device == "cuda":
        report["peak_gpu_bytes_decide"] = torch.cuda.max_memory_allocated()
        torch.cuda.empty_cache()
        torch.cuda.reset_peak_memory_stats()

    # --- translations: the translator architecture, prefix reuse on / off --------------------------------
    llm = build(load_config("qwen2.5-7b-instruct", args.smoke), device, dtype)
    report["llm_parameters"] = sum(p.numel() for p in llm.parameters())
    cache = PrefixCache(llm, enabled=True)
    gen = torch.Generator().manual_seed(2)
    shared = torch.randint(1000, 100_000, (args.translation_shared_tokens,), generator=gen).tolist()
    for bs in batches:
        rows = [shared + torch.randint(1000, 100_000, (args.translation_prompt_tokens - len(shared),),
                                       generator=gen).tolist() for _ in range(bs)]
        for reuse in (False, True):
            if over_budget(f"translate batch {bs} reuse {reuse}"):
                continue
            try:
                if reuse:
                    def run():
                        plan = cache.plan(rows, shared, 0, reserve=args.translation_new_tokens)
                        generate(llm, {"input_ids": plan.input_ids.to(device),
                                       "attention_mask": plan.attention_mask.to(device)},
                                 args.translation_new_tokens, **{cache_kwarg(llm): plan.cache})
                else:
                    ids = torch.tensor(rows, device=device)
                    def run():
                        generate(llm, {"input_ids": ids, "attention_mask": torch.ones_like(ids)},
                                 args.translation_new_tokens)
                wall = timed(run, args.reps)
                report["translate"].append({"batch": bs, "prefix_reuse": reuse, "wall_s": wall,
                                            "ms_per_translation": 1000 * wall / bs})
            except torch.OutOfMemoryError:
                report["skipped"].append(f"translate batch {bs} reuse {reuse}: out of memory")
                torch.cuda.empty_cache()
    if device == "cuda":
        report["peak_gpu_bytes_translate"] = torch.cuda.max_memory_allocated()

    best = max((r["decisions_per_s"] for r in report["decide"]), default=None)
    report["a2a_projection_minutes"] = A2A_DECISIONS / best / 60 if best else None
    print(f"\ndevice {report['device']} | {report['dtype']} | torch {report['torch']} | transformers "
          f"{report['transformers']} | matmul ceiling {report['ceiling_tflops']:.1f} TFLOP/s")
    print(f"{'stage':<10} {'batch':>5} {'reuse':>5} {'wall_s':>8} {'per_s':>8} {'ms_each':>8}")
    for r in report["decide"]:
        print(f"{'decide':<10} {r['batch']:>5} {str(r['prefix_reuse'])[0]:>5} {r['wall_s']:>8.3f} "
              f"{r['decisions_per_s']:>8.1f} "
              f"{1000 / r['decisions_per_s']:>8.1f}")
    for r in report["translate"]:
        print(f"{'translate':<10} {r['batch']:>5} {str(r['prefix_reuse'])[0]:>5} {r['wall_s']:>8.3f} "
              f"{r['batch'] / r['wall_s']:>8.1f} {r['ms_per_translation']:>8.1f}")
    if best:
        print(f"full A2A ({A2A_DECISIONS:,} decisions) at {best:.1f} decisions/s: "
              f"{report['a2a_projection_minutes']:.0f} minutes")
    for s in report["skipped"]:
        print(f"skipped: {s}")
    report["total_s"] = time.perf_counter() - t_start
    write_report(args.out, report, f" ({report['total_s']:.0f} s)")


if __name__ == "__main__":
    main()
