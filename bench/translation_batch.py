"""Translation cost per instruction at batch 1, 8 and 32, real SmolLM2 weights in-process, prefix reuse on:
the figure the paper's API translator (0.8-2.5 s per instruction) is compared with.

The 12 demo instructions are cycled to 32; each batch size translates all 32 (one warm-up batch first),
so every row does the same work. Prints a table, writes JSON.

    .venv/bin/python bench/translation_batch.py
    .venv/bin/python bench/translation_batch.py --batch_sizes 1,4 --instructions 8 --new_tokens 16
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TQDM_DISABLE", "1")

from report import write_report  # noqa: E402

from taravln_local.backends.base import GenerationConfig  # noqa: E402
from taravln_local.backends.hf.backend import create  # noqa: E402
from taravln_local.data.instructions import DEMO_EPISODES  # noqa: E402
from taravln_local.roles import PRINCIPLES, PromptSet, Translator  # noqa: E402

PAPER_S = (0.8, 2.5)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--batch_sizes", default="1,8,32")
    ap.add_argument("--instructions", type=int, default=32)
    ap.add_argument("--new_tokens", type=int, default=32)
    ap.add_argument("--llm", default="smollm2-135m-instruct-gguf")
    ap.add_argument("--out", default=str(Path(__file__).parent / "out" / "translation_batch.json"))
    args = ap.parse_args()
    translator = Translator(PromptSet(), PRINCIPLES)
    convs = [translator.conversation(f"farm_{k}", DEMO_EPISODES[k % len(DEMO_EPISODES)].instruction)
             for k in range(args.instructions)]
    backend = create({"llm": args.llm}, frozenset({"translate"}))
    gen = GenerationConfig(max_new_tokens=args.new_tokens)
    backend.chat(convs[:2], gen)  # warm-up, and the one prefill of the shared system turn
    rows = []
    for bs in [int(b) for b in args.batch_sizes.split(",")]:
        t0 = time.perf_counter()
        tokens = 0
        for start in range(0, len(convs), bs):
            tokens += sum(g.completion_tokens for g in backend.chat(convs[start:start + bs], gen))
        wall = time.perf_counter() - t0
        rows.append({"batch_size": bs, "instructions": len(convs), "wall_s": wall,
                     "ms_per_instruction": 1000 * wall / len(convs), "completion_tokens": tokens})
    print(f"\n{'batch':>5} {'instr':>5} {'wall_s':>7} {'ms/instr':>9} (the paper's API: {PAPER_S[0]}-{PAPER_S[1]} s each)")
    for r in rows:
        print(f"{r['batch_size']:>5} {r['instructions']:>5} {r['wall_s']:>7.2f} {r['ms_per_instruction']:>9.1f}")
    write_report(args.out, {"llm": args.llm, "new_tokens": args.new_tokens, "rows": rows})


if __name__ == "__main__":
    main()
