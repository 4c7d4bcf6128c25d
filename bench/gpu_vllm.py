"""The vLLM row of the GPU benchmark: decisions/s of vLLM's offline engine (what ``--model vllm`` runs) on the
Qwen2.5-VL-7B architecture with random weights (``load_format="dummy"``: no download), bf16, one GPU.

Same shape of work as ``bench/gpu.py``'s decide rows: one 640x360 frame per decision (299 visual tokens at the
checkpoint's pixel budget), ~800 text tokens before it of which the first 600 are the same in every row (the
system turn), a fixed answer length (``min_tokens = max_tokens``, EOS ignored), batch 1/8/32/64, prefix caching
on. Every call gets new frames, so only the text before the frame can come from the prefix cache, as between two
steps of an episode. The folder handed to vLLM is the bench config with the tokenizer and processor of our tiny
Qwen2.5-VL (its special-token ids written into the config), so nothing is downloaded.

Runs only where ``import vllm`` works; ``bench/gpu.sh`` calls it after ``gpu.py`` and says when it skipped it.
``--smoke`` runs the same code on a CPU with a shrunken head_dim-32 config (what vLLM's CPU build can serve).

    python bench/gpu_vllm.py                  # on an H100/H200-class machine with vLLM installed
    .venv-vllm/bin/python bench/gpu_vllm.py --smoke
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))  # run from a checkout without installing

from report import write_report  # noqa: E402  (bench/ is on sys.path when this script runs)

SMOKE_TEXT = {"hidden_size": 64, "intermediate_size": 128, "num_hidden_layers": 2, "num_attention_heads": 2,
              "num_key_value_heads": 1, "rope_scaling": {"type": "mrope", "mrope_section": [4, 6, 6]}}
SMOKE_VISION = {"depth": 2, "hidden_size": 64, "intermediate_size": 128, "num_heads": 2, "out_hidden_size": 64,
                "fullatt_block_indexes": [1]}
TOKEN_KEYS = ("image_token_id", "video_token_id", "vision_start_token_id", "vision_end_token_id")


def model_folder(dest: Path, smoke: bool) -> Path:
    """The bench config plus the tiny Qwen2.5-VL's tokenizer and processor files: a folder vLLM can load with
    dummy weights."""
    from taravln_local.testing import tiny_model_path

    tiny = tiny_model_path("qwen2.5-vl")
    tiny_cfg = json.loads((tiny / "config.json").read_text())
    cfg = json.loads((HERE / "configs" / "qwen2.5-vl-7b-instruct.json").read_text())
    cfg.update({k: tiny_cfg[k] for k in TOKEN_KEYS if k in tiny_cfg})
    text = tiny_cfg.get("text_config", {})
    cfg.update(bos_token_id=text.get("bos_token_id"), eos_token_id=text.get("eos_token_id"))
    cfg.pop("vision_token_id", None)
    if smoke:
        cfg.update(SMOKE_TEXT)
        cfg["vision_config"].update(SMOKE_VISION)
        cfg["max_position_embeddings"] = 4096
    dest.mkdir(parents=True, exist_ok=True)
    (dest / "config.json").write_text(json.dumps(cfg, indent=1))
    for name in ("tokenizer.json", "tokenizer_config.json", "chat_template.jinja", "processor_config.json",
                 "generation_config.json", "preprocessor_config.json"):
        if (tiny / name).is_file():
            shutil.copy(tiny / name, dest / name)
    return dest


def decision_prompts(cfg: dict, batch: int, text_tokens: int, shared_tokens: int, call: int):
    """``batch`` prompts as token ids with one frame placeholder each, and a fresh random frame per row."""
    import numpy as np
    from PIL import Image

    rng = np.random.default_rng(call)
    shared = np.random.default_rng(0).integers(100, 500, shared_tokens).tolist()
    prompts = []
    for row in range(batch):
        own = np.random.default_rng(1000 + row).integers(100, 500, text_tokens - shared_tokens).tolist()
        ids = shared + own + [cfg["vision_start_token_id"], cfg["image_token_id"], cfg["vision_end_token_id"]] + own[:8]
        frame = Image.fromarray(rng.integers(0, 255, (360, 640, 3), dtype=np.uint8))
        prompts.append({"prompt_token_ids": ids, "multi_modal_data": {"image": [frame]}})
    return prompts


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--batch_sizes", default="1,8,32,64")
    ap.add_argument("--decision_text_tokens", type=int, default=800)
    ap.add_argument("--decision_shared_tokens", type=int, default=600)
    ap.add_argument("--decision_new_tokens", type=int, default=48)
    ap.add_argument("--reps", type=int, default=2)
    ap.add_argument("--gpu_memory_utilization", type=float, default=0.85)
    ap.add_argument("--smoke", action="store_true", help="a shrunken config on the CPU build, to check the script")
    ap.add_argument("--out", default=os.path.join(os.environ.get("OUT", str(HERE / "out")), "gpu_vllm.json"))
    args = ap.parse_args()
    t_start = time.perf_counter()
    report: dict = {"smoke": args.smoke, "decide": [], "skipped": []}
    try:
        import vllm
        from vllm import LLM, SamplingParams
    except ImportError as exc:
        report["skipped"].append(f"vLLM row: vllm is not importable by {sys.executable} ({exc})")
        print(f"skipped: {report['skipped'][0]}")
        write_report(args.out, report)
        return
    import torch

    if not args.smoke and not torch.cuda.is_available():
        sys.exit("bench/gpu_vllm.py: no CUDA device (use --smoke to check the script on a CPU)")
    batches = [int(b) for b in args.batch_sizes.split(",")]
    if args.smoke:
        batches, args.decision_new_tokens, args.reps = batches[:2], 4, 1
    report.update(vllm=vllm.__version__, torch=torch.__version__,
                  device=torch.cuda.get_device_name(0) if torch.cuda.is_available() and not args.smoke else "cpu")
    with tempfile.TemporaryDirectory() as tmp:
        folder = model_folder(Path(tmp) / "model", args.smoke)
        cfg = json.loads((folder / "config.json").read_text())
        kwargs = dict(load_format="dummy", dtype="bfloat16", max_model_len=4096, enable_prefix_caching=True,
                      limit_mm_per_prompt={"image": 1, "video": 0}, disable_log_stats=False, seed=0)
        if args.smoke:
            kwargs.update(enforce_eager=True, kv_cache_memory_bytes=2**30)
        else:
            kwargs["gpu_memory_utilization"] = args.gpu_memory_utilization
        t0 = time.perf_counter()
        llm = LLM(model=str(folder), tokenizer=str(folder), **kwargs)
        report["engine_start_s"] = time.perf_counter() - t0
        params = SamplingParams(temperature=0.0, max_tokens=args.decision_new_tokens,
                                min_tokens=args.decision_new_tokens, ignore_eos=True)
        call = 0
        for bs in batches:
            walls, cached, prompt_tokens, ttft = [], 0, 0, []
            for rep in range(args.reps + 1):  # the first call fills the prefix cache: not timed
                call += 1
                prompts = decision_prompts(cfg, bs, args.decision_text_tokens, args.decision_shared_tokens, call)
                t0 = time.perf_counter()
                outs = llm.generate(prompts, [params] * bs, use_tqdm=False)
                wall = time.perf_counter() - t0
                if rep:
                    walls.append(wall)
                    cached += sum(o.num_cached_tokens or 0 for o in outs)
                    prompt_tokens += sum(len(o.prompt_token_ids) for o in outs)
                    ttft += [o.metrics.first_token_latency for o in outs if o.metrics is not None]
            wall = statistics.median(walls)
            report["decide"].append({"batch": bs, "wall_s": wall, "decisions_per_s": bs / wall,
                                     "prompt_tokens": prompt_tokens // (bs * args.reps),
                                     "prefix_cached_share": cached / prompt_tokens if prompt_tokens else 0.0,
                                     "ttft_p50_s": statistics.median(ttft) if ttft else None})
        llm.llm_engine.engine_core.shutdown()
    print(f"\nvLLM {report['vllm']} offline engine | {report['device']} | bf16 | engine start "
          f"{report['engine_start_s']:.0f} s")
    print(f"{'stage':<10} {'batch':>5} {'wall_s':>8} {'per_s':>8} {'ms_each':>8} {'cached':>7} {'ttft_p50':>9}")
    for r in report["decide"]:
        ttft = f"{r['ttft_p50_s']:.3f}" if r["ttft_p50_s"] is not None else "-"
        print(f"{'vllm':<10} {r['batch']:>5} {r['wall_s']:>8.3f} {r['decisions_per_s']:>8.1f} "
              f"{1000 / r['decisions_per_s']:>8.1f} {r['prefix_cached_share']:>7.0%} {ttft:>9}")
    report["total_s"] = time.perf_counter() - t_start
    write_report(args.out, report, f" ({report['total_s']:.0f} s)")


if __name__ == "__main__":
    main()
