"""GPU smoke test of the ``hf`` backend (run it through ``bench/gpu_smoke.sh``).

Builds (or reuses) tiny random Qwen2.5-VL and Qwen2 models, loads them on CUDA with the backend's
defaults (bf16, device_map auto), answers batches of navigator conversations on a 640x360 frame and a
batch of translator conversations, and prints device, dtype, visual tokens, load time, per-batch
latency and peak GPU memory -- then one JSON line with the same numbers. The models are random, so
the timings measure the pipeline (processor, padding, one generate per batch), not a real VLM.

    bash bench/gpu_smoke.sh --batch_sizes 1,4,8 --max_new_tokens 16
    python bench/gpu_smoke.py --max_pixels 57600      # 66 visual tokens per frame instead of 299

Exit codes: 0 ok, 2 no CUDA, 1 a check failed (the line says which).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def fail(message: str, code: int = 1) -> None:
    print(f"gpu_smoke: FAIL: {message}", flush=True)
    sys.exit(code)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch_sizes", default="1,4,8", help="comma-separated decide batch sizes")
    ap.add_argument("--max_new_tokens", type=int, default=16)
    ap.add_argument("--max_pixels", type=int, default=None, help="frame pixel budget (default: checkpoint's)")
    ap.add_argument("--repeats", type=int, default=3, help="timed repeats per batch size (after one warm-up)")
    args = ap.parse_args(argv)

    import torch

    if not torch.cuda.is_available():
        fail(f"CUDA is not available (torch {torch.__version__}, built for CUDA {torch.version.cuda}); "
             "this smoke test needs a GPU", code=2)

    from PIL import Image

    from taravln_local.backends.base import GenerationConfig
    from taravln_local.backends.hf.backend import create
    from taravln_local.messages import Conversation, ImagePart, TextPart

    frame = Path(tempfile.mkdtemp(prefix="gpu_smoke_")) / "frame_0'0.jpg"
    Image.new("RGB", (640, 360), (60, 140, 40)).save(frame)
    model_args = {"llm": "tiny:qwen2", "vlm": "tiny:qwen2.5-vl"}
    if args.max_pixels:
        model_args["max_pixels"] = str(args.max_pixels)

    t0 = time.perf_counter()
    backend = create(model_args, frozenset({"translate", "stl", "decide"}))
    load_s = time.perf_counter() - t0
    info = backend.describe()
    vlm, llm = info["models"]["vlm"], info["models"]["llm"]
    print(f"device      {torch.cuda.get_device_name(0)} | torch {torch.__version__} | CUDA {torch.version.cuda}")
    print(f"dtype       {info['dtype']} (vlm {vlm['dtype']} on {vlm['device']}, llm {llm['dtype']} on {llm['device']})")
    print(f"attention   {vlm['attn_implementation']} | device_map {info['device_map']}")
    print(f"load        {load_s:.2f} s for both (build/cache included); vlm {vlm['load_s']} s, llm {llm['load_s']} s")
    if not vlm["device"].startswith("cuda") or info["dtype"] not in ("bfloat16", "float16"):
        fail(f"expected a 16-bit model on CUDA, got {info['dtype']} on {vlm['device']}")

    gen = GenerationConfig(max_new_tokens=args.max_new_tokens)

    def decide(i: int) -> Conversation:
        return Conversation(system="You are a navigator.", meta={"stage": "decide", "time": "0'0"},
                            user=[TextPart(f"Subtask {i}: go forward along the row. Frame:"), ImagePart(frame)])

    results = {"device": torch.cuda.get_device_name(0), "dtype": info["dtype"], "load_s": round(load_s, 3),
               "visual_tokens_expected": vlm["visual_tokens_640x360"], "decide": {}}
    for bs in [int(b) for b in args.batch_sizes.split(",") if b]:
        convs = [decide(i) for i in range(bs)]
        backend.chat(convs, gen)  # warm-up: CUDA kernels, allocator
        torch.cuda.synchronize()
        torch.cuda.reset_peak_memory_stats()
        walls = []
        for _ in range(args.repeats):
            t = time.perf_counter()
            gens = backend.chat(convs, gen)
            torch.cuda.synchronize()
            walls.append(time.perf_counter() - t)
        errors = [g.error for g in gens if g.error]
        if errors:
            fail(f"batch {bs}: {errors[0]}")
        tokens = sorted({tuple(g.extra["visual_tokens"]) for g in gens})
        if tokens != [(vlm["visual_tokens_640x360"],)]:
            fail(f"batch {bs}: visual tokens {tokens}, expected {vlm['visual_tokens_640x360']} per frame")
        best = min(walls)
        peak = torch.cuda.max_memory_allocated()
        print(f"decide bs={bs:<3d} batch {best * 1e3:8.1f} ms  per conv {best / bs * 1e3:7.1f} ms  "
              f"prompt {gens[0].prompt_tokens} tok (visual {tokens[0][0]})  completion {gens[0].completion_tokens}  "
              f"peak {peak / 2**20:.1f} MiB")
        results["decide"][bs] = {"batch_s": round(best, 4), "per_conversation_s": round(best / bs, 4),
                                 "prompt_tokens": gens[0].prompt_tokens, "visual_tokens": tokens[0][0],
                                 "peak_memory_bytes": peak}

    translators = [Conversation(system="Rewrite the instruction.", user=f"go go forward {i}",
                                meta={"stage": "translate"}) for i in range(4)]
    backend.chat(translators, gen)
    t = time.perf_counter()
    gens = backend.chat(translators, gen)
    torch.cuda.synchronize()
    text_s = time.perf_counter() - t
    print(f"translator bs=4 batch {text_s * 1e3:8.1f} ms  prompt {gens[0].prompt_tokens} tok")
    results["translator_bs4_s"] = round(text_s, 4)
    results["memory_reserved_bytes"] = torch.cuda.memory_reserved()
    print(f"memory      allocated {torch.cuda.memory_allocated() / 2**20:.1f} MiB, "
          f"reserved {torch.cuda.memory_reserved() / 2**20:.1f} MiB")
    backend.close()
    print("gpu_smoke: OK " + json.dumps(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
