"""Prefix reuse on vs off in the hf text LLM: the demo's translation and subtask-list prompts, real SmolLM2
weights, one process, alternating repetitions after a warm-up (median and spread of the wall time).

Greedy answers are identical either way (checked here, and in tests/test_hf_prefix.py), so the two
modes do exactly the same decoding work: the difference is the prefill of the shared system turn.

    .venv/bin/python bench/prefix_reuse.py                 # prints a table, writes bench/out/prefix_reuse.json
    .venv/bin/python bench/prefix_reuse.py --reps 5 --batch 4
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TQDM_DISABLE", "1")

from report import write_report  # noqa: E402

from taravln_local.backends.base import GenerationConfig  # noqa: E402
from taravln_local.backends.hf.backend import create  # noqa: E402
from taravln_local.data.instructions import DEMO_EPISODES  # noqa: E402
from taravln_local.roles import PRINCIPLES, PromptSet, SubtaskListBuilder, Translator  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--batch", type=int, default=12)
    ap.add_argument("--new_tokens", type=int, default=32)
    ap.add_argument("--out", default=str(Path(__file__).parent / "out" / "prefix_reuse.json"))
    args = ap.parse_args()
    prompts = PromptSet()
    episodes = DEMO_EPISODES[: args.batch]
    stages = {
        "translate": [Translator(prompts, PRINCIPLES).conversation(e.episode_id, e.instruction) for e in episodes],
        "stl": [SubtaskListBuilder(prompts).conversation(e.episode_id, e.translation) for e in episodes],
    }
    backend = create({"llm": "smollm2-135m-instruct-gguf"}, frozenset({"translate", "stl"}))
    model = backend.models["llm"]
    gen = GenerationConfig(max_new_tokens=args.new_tokens)
    rows, report = [], {}
    for stage, convs in stages.items():
        walls: dict[str, list[float]] = {"on": [], "off": []}
        texts: dict[str, list[str]] = {}
        backend.chat(convs, gen)  # warm-up (and the one prefill of the shared prefix)
        for _ in range(args.reps):
            for flag in ("on", "off"):
                model.prefix_cache.enabled = flag == "on"
                t0 = time.perf_counter()
                gens = backend.chat(convs, gen)
                walls[flag].append(time.perf_counter() - t0)
                texts[flag] = [g.text for g in gens]
        cached = gens[0].extra.get("prefix_cached_tokens", 0) if flag == "on" else None
        on, off = statistics.median(walls["on"]), statistics.median(walls["off"])
        report[stage] = {"wall_s_on": walls["on"], "wall_s_off": walls["off"], "speedup": off / on,
                         "prompt_tokens": gens[0].prompt_tokens, "identical_answers": texts["on"] == texts["off"],
                         "batch": len(convs), "new_tokens": args.new_tokens}
        model.prefix_cache.enabled = True
        cached = backend.chat(convs[:1], gen)[0].extra.get("prefix_cached_tokens", 0)
        report[stage]["prefix_cached_tokens_per_prompt"] = cached
        rows.append((stage, len(convs), gens[0].prompt_tokens, cached, off, on, off / on, texts["on"] == texts["off"]))
    print(f"\n{'stage':<10} {'batch':>5} {'prompt':>6} {'cached':>6} {'off_s':>7} {'on_s':>7} {'speedup':>7} identical")
    for stage, n, prompt, cached, off, on, ratio, same in rows:
        print(f"{stage:<10} {n:>5} {prompt:>6} {cached:>6} {off:>7.2f} {on:>7.2f} {ratio:>6.2f}x {same}")
    write_report(args.out, report)


if __name__ == "__main__":
    main()
