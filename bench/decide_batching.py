"""Step-synchronous batched decisions vs one episode at a time (the authors' loop), same tiny VLM, same
episodes, one process: decisions/s and where the time goes (prefill vs decode around ``generate``).

The demo set's oracle subtask lists are replayed (no LLM), the translator is off, early termination is
off so every batch size makes exactly the same calls, and the corrected protocol keeps a random
navigator's episodes alive. Prints a table and writes JSON.

    .venv/bin/python bench/decide_batching.py                          # batch 1 and 8, all 12 demo episodes
    .venv/bin/python bench/decide_batching.py --batch_sizes 1,4,12 --episodes farm_1,farm_2
"""

from __future__ import annotations

import argparse
import logging
import os
import tempfile
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TQDM_DISABLE", "1")

from report import write_report  # noqa: E402

from taravln_local.config import RunConfig  # noqa: E402
from taravln_local.data.dataset_root import resolve_dataset_root  # noqa: E402
from taravln_local.data.demo import RESPONSES_FILE  # noqa: E402
from taravln_local.pipeline import run_evaluation  # noqa: E402


def measure(batch_size: int, episodes: str | None, max_new_tokens: int, out: Path) -> dict:
    responses = resolve_dataset_root("demo") / RESPONSES_FILE
    res = run_evaluation(RunConfig(
        dataset="demo", output_path=str(out), model="hf", model_args="vlm=tiny:qwen2.5-vl,max_pixels=57600",
        translator="off", llm_model="replay", llm_model_args=f"responses={responses}", episodes=episodes,
        batch_size=batch_size, early_stop="off", protocol="corrected", max_new_tokens=max_new_tokens,
        bertscore="off", resume="off", progress="off"))
    d = res["profile"]["decide"]
    return {"batch_size": batch_size, "calls": d["calls"], "batches": d["batches"], "wall_s": d["batch_seconds"],
            "decisions_per_s": d["calls"] / d["batch_seconds"], "prefill_s": d["prefill_s"],
            "decode_s": d["decode_s"], "prompt_tokens": d["prompt_tokens"], "completion_tokens": d["completion_tokens"]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--batch_sizes", default="1,8")
    ap.add_argument("--episodes", default=None)
    ap.add_argument("--max_new_tokens", type=int, default=32)
    ap.add_argument("--out", default=str(Path(__file__).parent / "out" / "decide_batching.json"))
    args = ap.parse_args()
    logging.disable(logging.WARNING)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for bs in [int(b) for b in args.batch_sizes.split(",")]:
            rows.append(measure(bs, args.episodes, args.max_new_tokens, Path(tmp) / f"b{bs}"))
    base = rows[0]["decisions_per_s"]
    print(f"\n{'batch':>5} {'calls':>5} {'batches':>7} {'wall_s':>7} {'dec/s':>6} {'vs_first':>8} {'prefill_s':>9} {'decode_s':>8}")
    for r in rows:
        print(f"{r['batch_size']:>5} {r['calls']:>5} {r['batches']:>7} {r['wall_s']:>7.2f} {r['decisions_per_s']:>6.2f} "
              f"{r['decisions_per_s'] / base:>7.2f}x {r['prefill_s']:>9.2f} {r['decode_s']:>8.2f}")
    write_report(args.out, rows)


if __name__ == "__main__":
    main()
