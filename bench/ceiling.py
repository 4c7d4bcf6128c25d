"""How close a run came to the machine: a dense matmul's FLOP/s in the model's dtype (the ceiling), and
each stage's achieved FLOP/s from its token counts and the model's parameter count.

Achieved FLOP/s counts the weight matmuls only, 2 x parameters per token processed (prompt tokens not
served from the prefix cache, plus generated ones), so it is a lower bound: attention over long prompts
is extra work it leaves out. The ratio says how much of the ceiling the stage used.

    .venv/bin/python bench/ceiling.py                          # the ceiling alone
    .venv/bin/python bench/ceiling.py --results out/demo/results.json
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import torch
from report import write_report


def matmul_flops(dtype: torch.dtype, device: str, n: int = 2048, reps: int = 5) -> float:
    """Median FLOP/s of an n x n x n matmul (after a warm-up)."""
    a = torch.randn(n, n, dtype=dtype, device=device)
    b = torch.randn(n, n, dtype=dtype, device=device)
    times = []
    for k in range(reps + 1):
        if device == "cuda":
            torch.cuda.synchronize()
        t0 = time.perf_counter()
        a @ b
        if device == "cuda":
            torch.cuda.synchronize()
        if k:  # the first one is the warm-up
            times.append(time.perf_counter() - t0)
    return 2 * n ** 3 / statistics.median(times)


def stage_models(results: dict) -> dict[str, dict]:
    """The model description serving each stage (hf backends describe their parameters)."""
    backends = results.get("backends") or {}
    nav, llm = backends.get("navigator") or {}, backends.get("llm") or backends.get("navigator") or {}
    return {"translate": (llm.get("models") or {}).get("llm"), "stl": (llm.get("models") or {}).get("llm"),
            "decide": (nav.get("models") or {}).get("vlm")}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--results", default=None, help="a run's results.json (hf backend)")
    ap.add_argument("--n", type=int, default=2048)
    ap.add_argument("--out", default=str(Path(__file__).parent / "out" / "ceiling.json"))
    args = ap.parse_args()
    device = "cuda" if torch.cuda.is_available() else "cpu"
    dtype = torch.bfloat16 if device == "cuda" else torch.float32
    ceiling = matmul_flops(dtype, device, args.n)
    report = {"device": torch.cuda.get_device_name(0) if device == "cuda" else "cpu",
              "dtype": str(dtype).removeprefix("torch."), "ceiling_flops": ceiling, "stages": {}}
    print(f"ceiling: {ceiling / 1e9:.1f} GFLOP/s ({report['dtype']} matmul {args.n}^3 on {report['device']})")
    if args.results:
        results = json.loads(Path(args.results).read_text())
        print(f"{'stage':<10} {'params':>12} {'tokens':>9} {'wall_s':>8} {'GFLOP/s':>9} {'of ceiling':>10}")
        for stage, model in stage_models(results).items():
            prof = (results.get("profile") or {}).get(stage) or {}
            if not model or not prof.get("calls") or not prof.get("batch_seconds"):
                continue
            tokens = prof["prompt_tokens"] - prof.get("prefix_cached_tokens", 0) + prof["completion_tokens"]
            achieved = 2 * model["parameters"] * tokens / prof["batch_seconds"]
            report["stages"][stage] = {"parameters": model["parameters"], "tokens": tokens,
                                       "wall_s": prof["batch_seconds"], "achieved_flops": achieved,
                                       "fraction_of_ceiling": achieved / ceiling}
            print(f"{stage:<10} {model['parameters']:>12,} {tokens:>9} {prof['batch_seconds']:>8.2f} "
                  f"{achieved / 1e9:>9.2f} {100 * achieved / ceiling:>9.2f}%")
    write_report(args.out, report)


if __name__ == "__main__":
    main()
