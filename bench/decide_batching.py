"""Step-synchronous batched decisions vs one episode at a time (the authors' loop), same tiny VLM, same
episodes, one process: decisions/s and where the time goes (prefill vs decode around ``generate``).

The demo set's oracle subtask lists are replayed (no LLM), the translator is off, early termination is
off so every row makes exactly the same calls, and the corrected protocol keeps a random navigator's
episodes alive. Rows:

* ``authors`` -- one episode at a time, every prompt prefilled whole (``prefix_cache=off``): the
  authors' loop of one blocking call per frame;
* ``N`` -- up to N live episodes per ``generate`` with prefix reuse (``1`` is one at a time with reuse).

The demo set has 12 episodes, so a batch of 8 is 8 + 4 at each step. ``--copies 2`` runs two copies of
it (24 episodes, three full batches of 8 per step). Prints a table and writes JSON.

    .venv/bin/python bench/decide_batching.py                          # authors, 1, 8 on 2 copies of the demo set
    .venv/bin/python bench/decide_batching.py --rows authors,1,4,12 --copies 1 --episodes farm_1,farm_2
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import shutil
import tempfile
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TQDM_DISABLE", "1")

from report import write_report  # noqa: E402

from taravln_local.config.run_config import RunConfig  # noqa: E402
from taravln_local.data.dataset_root import resolve_dataset_root  # noqa: E402
from taravln_local.data.demo import RESPONSES_FILE  # noqa: E402
from taravln_local.commands.run_command import run_evaluation  # noqa: E402

AUTHORS = "authors"


def demo_copies(root: Path, copies: int) -> tuple[Path, Path]:
    """The demo set ``copies`` times over (copy k renames ``farm_1`` to ``farm_<k*100+1>``), with its replay
    answers: the same frames and subtask lists, more episodes live at each step."""
    demo = resolve_dataset_root("demo")
    responses = json.loads((demo / RESPONSES_FILE).read_text())
    out: dict = {}
    for k in range(copies):
        for eid, answers in responses.items():
            scene, num = eid.rsplit("_", 1)
            new = f"{scene}_{k * 100 + int(num)}" if k else eid
            shutil.copytree(demo / eid, root / new)
            info = json.loads((root / new / "info.json").read_text())
            (root / new / "info.json").write_text(json.dumps({**info, "episode_id": new}))
            out[new] = answers
    (root / RESPONSES_FILE).write_text(json.dumps(out))
    return root, root / RESPONSES_FILE


def measure(row: str, dataset: str, responses: Path, episodes: str | None, max_new_tokens: int, out: Path) -> dict:
    authors = row == AUTHORS
    batch_size = 1 if authors else int(row)
    args = "vlm=tiny:qwen2.5-vl,max_pixels=57600" + (",prefix_cache=off" if authors else "")
    res = run_evaluation(RunConfig(
        dataset=dataset, output_path=str(out), model="hf", model_args=args,
        translator="off", llm_model="replay", llm_model_args=f"responses={responses}", episodes=episodes,
        batch_size=batch_size, early_stop="off", protocol="corrected", max_new_tokens=max_new_tokens,
        bertscore="off", resume="off", progress="off")).to_json()
    d = res["profile"]["decide"]
    return {"row": row, "batch_size": batch_size, "prefix_reuse": not authors, "calls": d["calls"],
            "batches": d["batches"], "wall_s": d["batch_seconds"], "decisions_per_s": d["calls"] / d["batch_seconds"],
            "prefill_s": d["prefill_s"], "decode_s": d["decode_s"], "prompt_tokens": d["prompt_tokens"],
            "prefix_cached_tokens": d.get("prefix_cached_tokens", 0), "completion_tokens": d["completion_tokens"]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rows", default=f"{AUTHORS},1,8", help="authors and/or batch sizes, comma-separated")
    ap.add_argument("--batch_sizes", default=None, help="batch sizes only (prefix reuse on), e.g. 1,8")
    ap.add_argument("--copies", type=int, default=2, help="copies of the 12 demo episodes")
    ap.add_argument("--episodes", default=None)
    ap.add_argument("--max_new_tokens", type=int, default=32)
    ap.add_argument("--out", default=str(Path(__file__).parent / "out" / "decide_batching.json"))
    args = ap.parse_args()
    logging.disable(logging.WARNING)
    names = (args.batch_sizes or args.rows).split(",")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        dataset, responses = demo_copies(Path(tmp) / "data", max(1, args.copies))
        for name in names:
            rows.append(measure(name.strip(), str(dataset), responses, args.episodes, args.max_new_tokens,
                                Path(tmp) / f"run-{name}"))
    first = rows[0]["decisions_per_s"]
    one = next((r["decisions_per_s"] for r in rows if r["row"] == "1"), None)
    print(f"\n{'row':>7} {'calls':>5} {'batches':>7} {'wall_s':>7} {'dec/s':>6} {'vs_first':>8} {'vs_bs1':>7} "
          f"{'prefill_s':>9} {'decode_s':>8} {'cached%':>7}")
    for r in rows:
        r["vs_first"] = r["decisions_per_s"] / first
        r["vs_batch1"] = r["decisions_per_s"] / one if one else None
        cached = 100 * r["prefix_cached_tokens"] / max(1, r["prompt_tokens"])
        vs1 = f"{r['vs_batch1']:>6.2f}x" if one else f"{'-':>7}"
        print(f"{r['row']:>7} {r['calls']:>5} {r['batches']:>7} {r['wall_s']:>7.2f} {r['decisions_per_s']:>6.2f} "
              f"{r['vs_first']:>7.2f}x {vs1} {r['prefill_s']:>9.2f} {r['decode_s']:>8.2f} {cached:>6.1f}%")
    write_report(args.out, rows)


if __name__ == "__main__":
    main()
