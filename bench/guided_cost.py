"""What guided decoding costs and buys: the same demo episodes with ``--guided off`` and ``--guided on``,
back to back in one process, real SmolLM2-135M weights (translator, subtask list) and a tiny random
Qwen2.5-VL (navigator), in-process ``hf``.

Prints, per stage and mode: batch wall time, completion tokens, tokens/s, answers the parsers could not
use; and per mode: aborted episodes and fallbacks. Timings on a loaded 2-core machine swing: compare the
two modes of one run, not runs of different days.

    .venv/bin/python bench/guided_cost.py                      # 6 demo episodes, faithful protocol
    .venv/bin/python bench/guided_cost.py --episodes farm_1,farm_2 --protocol corrected
"""

from __future__ import annotations

import argparse
import os
import tempfile
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TQDM_DISABLE", "1")

from taravln_local.config.run_config import RunConfig  # noqa: E402
from taravln_local.commands.run_command import run_evaluation  # noqa: E402
from taravln_local.stages import STAGES  # noqa: E402

DEFAULT_EPISODES = "farm_1,greenhouse_1,forest_1,mountain_1,garden_1,village_1"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--episodes", default=DEFAULT_EPISODES)
    ap.add_argument("--protocol", default="faithful", choices=("faithful", "corrected"))
    args = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for guided in ("off", "on"):
            res = run_evaluation(RunConfig(
                dataset="demo", output_path=str(Path(tmp) / guided), model="hf",
                model_args="llm=smollm2-135m-instruct-gguf,vlm=tiny:qwen2.5-vl,max_pixels=57600",
                episodes=args.episodes, batch_size=12, guided=guided, protocol=args.protocol,
                stl_fallback="single" if args.protocol == "corrected" else "abort",
                llm_max_new_tokens=512, max_new_tokens=192, bertscore="off", offline=True, progress="off")).to_json()
            rows.append((guided, res))
    print(f"\n{'mode':<5} {'stage':<10} {'calls':>5} {'wall_s':>8} {'compl_tok':>9} {'tok/s':>7} {'unparsed':>8}")
    for guided, res in rows:
        for stage in STAGES:
            p = res["profile"][stage]
            print(f"{guided:<5} {stage:<10} {p['calls']:>5} {p['batch_seconds']:>8.2f} {p['completion_tokens']:>9} "
                  f"{(p['tokens_per_s'] or 0):>7.1f} {res['calls']['parse_failures'][stage]:>8}")
        ns = res["n-samples"]
        print(f"{guided:<5} episodes scored {ns['effective']}, aborted {ns['aborted']}, "
              f"fallbacks {res['calls']['n_stl_fallbacks']}, run wall {res['profile']['wall_s']:.1f} s")


if __name__ == "__main__":
    main()
