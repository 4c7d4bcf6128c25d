"""Early termination: decision calls made vs the authors' loop, with the metrics shown identical, on the
demo set (its oracle answers) and on a generated larger set (random labels and random answers); and a
finished run started again makes no model call at all.

With ``--early_stop off`` the runner makes exactly the authors' calls (their horizon, cut after the third
STOP), so that run's count is the reference; ``--early_stop on`` must give the same type / stop_t / SR /
NE / ISR for every episode with fewer calls. Replay backends: no model, seconds on a CPU.

    .venv/bin/python bench/early_termination.py                 # demo + 120 generated episodes
    .venv/bin/python bench/early_termination.py --generated 400 --protocol corrected
"""

from __future__ import annotations

import argparse
import json
import logging
import random
import tempfile
from pathlib import Path

from PIL import Image
from report import write_report

from taravln_local.actions import ACTIONS, FORWARD, LEFT_ROTATE, RIGHT_ROTATE, STOP, WAIT
from taravln_local.config.run_config import RunConfig
from taravln_local.data.dataset_root import resolve_dataset_root
from taravln_local.data.demo import RESPONSES_FILE
from taravln_local.data.episode import SCENES
from taravln_local.commands.run_command import run_evaluation
from taravln_local.timecode import horizon_tara

STL = ('<subtask_list>[{"step": 1, "subtask": "walk", "start_condition": "always", "end_condition": "near"}, '
       '{"step": 2, "subtask": "stop", "start_condition": "near", "end_condition": "there"}]</subtask_list>')
STATES = ["Subtask NO.1 keeps state of doing", "Subtask NO.1 changes from pending to doing",
          "Subtask NO.1 changes from doing to done", "Subtask NO.2 changes from pending to doing",
          "Subtask NO.2 changes from doing to done"]
METRICS = ("status", "type", "stop_t", "SR", "NE", "ISR")


def generated_set(root: Path, n: int, seed: int) -> Path:
    """``n`` episodes with random FORWARD / rotate / STOP labels, tiny frames, and random answers."""
    rng = random.Random(seed)
    responses = {}
    frame = Image.new("RGB", (64, 36), (90, 140, 60))
    for k in range(n):
        eid = f"{SCENES[k % len(SCENES)]}_{k + 1}"
        sst = round(rng.uniform(4.0, 30.0), 1)
        fwd = round(rng.uniform(0.5, sst), 1)
        turn = rng.choice([LEFT_ROTATE, RIGHT_ROTATE])
        labels = [(0.0, 0.4, WAIT), (0.4, fwd, FORWARD), (fwd, sst, turn), (sst, 999, STOP)]
        d = root / eid
        (d / "frames").mkdir(parents=True)
        (d / "info.json").write_text(json.dumps({"episode_id": eid, "instruction": "walk to the barrel",
                                                 "length": rng.choice([-1.0, 12.5]), "subtask_count": 2}))
        (d / "label.json").write_text(json.dumps([{"time_range": [s, e], "action": a} for s, e, a in labels]))
        decide = {}
        for t in horizon_tara(sst):
            frame.save(d / "frames" / f"frame_{t}.jpg")
            action = rng.choices(ACTIONS, weights=[6, 2, 2, 1])[0]
            decide[str(t)] = f"<action> {action} </action><state> {rng.choice(STATES)} </state>"
        responses[eid] = {"translator": "<after_instruction>Walk to the barrel.</after_instruction>", "stl": STL,
                          "decide": decide}
    (root / "responses.json").write_text(json.dumps(responses))
    return root / "responses.json"


def records(out: Path) -> dict[str, dict]:
    return {r["episode_id"]: r for r in map(json.loads, (out / "samples_a2a.jsonl").read_text().splitlines())}


def compare(dataset: str, responses: Path, protocol: str, tmp: Path, name: str) -> dict:
    runs = {}
    for mode in ("off", "on"):
        cfg = RunConfig(dataset=dataset, output_path=str(tmp / f"{name}_{mode}"), model="replay",
                        model_args=f"responses={responses}", early_stop=mode, protocol=protocol, batch_size=8,
                        bertscore="off", progress="off")
        runs[mode] = (run_evaluation(cfg).to_json(), records(Path(cfg.output_path)), cfg)
    (res_off, off, _), (res_on, on, cfg_on) = runs["off"], runs["on"]
    again = run_evaluation(cfg_on).to_json()["profile"]  # the same command on the finished folder: resume
    identical = all({k: on[e][k] for k in METRICS} == {k: off[e][k] for k in METRICS} for e in off)
    made_off, made_on = res_off["calls"]["n_decision_calls_ok"], res_on["calls"]["n_decision_calls_ok"]
    return {"set": name, "episodes": len(off), "authors_calls": res_off["calls"]["n_decision_calls_upstream"],
            "calls_early_stop_off": made_off, "calls_early_stop_on": made_on,
            "saved_pct": 100.0 * (1 - made_on / made_off) if made_off else None,
            "upstream_range_with_early_stop": res_on["calls"]["n_decision_calls_upstream_range"],
            "metrics_identical": identical,
            "resumed_run_model_calls": sum(again[s]["calls"] for s in ("translate", "stl", "decide"))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--generated", type=int, default=120)
    ap.add_argument("--protocol", default="faithful", choices=("faithful", "corrected"))
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--out", default=str(Path(__file__).parent / "out" / "early_termination.json"))
    args = ap.parse_args()
    logging.disable(logging.WARNING)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        demo = resolve_dataset_root("demo")
        rows.append(compare(str(demo), demo / RESPONSES_FILE, args.protocol, tmp, "demo"))
        if args.generated:
            responses = generated_set(tmp / "generated", args.generated, args.seed)
            rows.append(compare(str(tmp / "generated"), responses, args.protocol, tmp, "generated"))
    print(f"\n{'set':<10} {'episodes':>8} {'authors':>8} {'made':>6} {'saved':>7} {'identical':>9} {'resumed_calls':>13}")
    for r in rows:
        print(f"{r['set']:<10} {r['episodes']:>8} {r['authors_calls']:>8} {r['calls_early_stop_on']:>6} "
              f"{r['saved_pct']:>6.1f}% {str(r['metrics_identical']):>9} {r['resumed_run_model_calls']:>13}")
    write_report(args.out, rows)


if __name__ == "__main__":
    main()
