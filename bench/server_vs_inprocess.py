"""Decisions/s three ways, one model, the same episodes, in one run: ``hf`` in-process, vLLM in-process
(``--model vllm``) and vLLM served (``vllm serve`` on 127.0.0.1, ``--model openai``).

Every row is an ordinary ``run`` of the CLI in its own process, so each engine starts cold and is timed as a user
would meet it: the tiny head_dim-32 Qwen2.5-VL (random weights: vLLM's CPU attention needs head_dim >= 32)
serves every stage in all three rows (``llm = vlm``), in one dtype, with the same pixel budget, ``--guided on``,
the same batch of episodes stepped together (the served row keeps as many requests in flight). Each venv builds
the tiny model with its own transformers, into its own cache folder; the factory is seeded, so the weights and
tokenizer files are byte-identical (checked: same sha256). vLLM needs
transformers < 5.20, so its rows run from ``.venv-vllm`` (``bash scripts/install_vllm_cpu.sh``), the ``hf`` row
and the HTTP client from ``.venv``.

Per row: the engine's start (model load; for the server, until ``/health`` answers), the decide stage's calls,
their batch seconds and decisions/s (calls / batch seconds: the time the runner waited for answers), the whole
run's wall, the prompt tokens served from a prefix cache, and how many actions agree with the ``hf`` row (greedy
in all three; float differences between engines may flip a random model's answer). Then the ratios against the
``hf`` row. Timings on a loaded 2-core machine swing: compare the rows of one run.

    .venv/bin/python bench/server_vs_inprocess.py                        # 12 demo episodes, batch 12
    .venv/bin/python bench/server_vs_inprocess.py --episodes farm_1,forest_2 --batch_size 2 --dtype bfloat16

Writes ``$OUT/server_vs_inprocess.json`` (else ``bench/out/``).
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT))  # run from a checkout without installing

from report import write_report  # noqa: E402  (bench/ is on sys.path when this script runs)
from taravln_local.testing.process_group import stop_process_group  # noqa: E402

MODEL = "tiny:qwen2.5-vl-hd32"
SERVED_NAME = "tiny-vl"
START_TIMEOUT_S = 400


def _python(flag: str | None, env_name: str | None, venv: str) -> str:
    if flag:
        return flag
    if env_name and os.environ.get(env_name):
        return os.environ[env_name]
    candidate = ROOT / venv / "bin" / "python"
    return str(candidate) if candidate.is_file() else sys.executable


def _env(tree: bool = True) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env.update(HF_HUB_OFFLINE="1", TRANSFORMERS_OFFLINE="1", TOKENIZERS_PARALLELISM="false")
    if tree:
        env["PYTHONPATH"] = str(ROOT)
    return env


def _run_cli(python: str, out: Path, model: str, model_args: str, args: argparse.Namespace) -> dict:
    """One ``run``; its results.json and the wall of the whole process."""
    command = [python, "-m", "taravln_local.eval", "run", "--dataset", "demo", "--output_path", str(out),
               "--model", model, "--model_args", model_args, "--episodes", args.episodes,
               "--batch_size", str(args.batch_size), "--guided", "on", "--bertscore", "off", "--offline",
               "--progress", "off"]
    t0 = time.monotonic()
    proc = subprocess.run(command, env=_env(), capture_output=True, text=True, check=False)
    wall = time.monotonic() - t0
    if proc.returncode != 0:
        sys.exit(f"bench: {model} run failed ({proc.returncode}):\n{(proc.stdout + proc.stderr)[-3000:]}")
    results = json.loads((out / "results.json").read_text())
    results["_process_wall_s"] = wall
    return results


def _actions(folder: Path) -> list[str | None]:
    records = [json.loads(line) for line in (folder / "samples_a2a.jsonl").read_text().splitlines()]
    return [s["action"] for r in sorted(records, key=lambda r: r["episode_id"]) for s in r["steps"]]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_until_up(proc: subprocess.Popen, port: int, log: Path) -> float:
    t0 = time.monotonic()
    while time.monotonic() - t0 < START_TIMEOUT_S:
        if proc.poll() is not None:
            sys.exit(f"bench: vllm serve exited with {proc.returncode}:\n{log.read_text()[-3000:]}")
        try:
            with urllib.request.urlopen(f"http://127.0.0.1:{port}/health", timeout=2) as answer:
                if answer.status == 200:
                    return time.monotonic() - t0
        except OSError:
            pass
        time.sleep(1.0)
    sys.exit(f"bench: vllm serve not up after {START_TIMEOUT_S} s:\n{log.read_text()[-3000:]}")


def _served_row(args: argparse.Namespace, tmp: Path) -> tuple[dict, float]:
    """``vllm serve`` on loopback, then a ``--model openai`` run against it; (results, the server's start)."""
    folder = subprocess.run([args.hf_python, "-c", "from taravln_local.testing import tiny_model_path; "
                             f"print(tiny_model_path({MODEL.removeprefix('tiny:')!r}))"],
                            env=_env(), capture_output=True, text=True, check=True).stdout.strip()
    port, log = _free_port(), tmp / "server.log"
    serve = [str(Path(args.vllm_python).parent / "vllm"), "serve", folder, "--host", "127.0.0.1", "--port", str(port),
             "--served-model-name", SERVED_NAME, "--dtype", args.dtype, "--enforce-eager", "--max-model-len", "4096",
             "--mm-processor-kwargs", json.dumps({"max_pixels": args.max_pixels}),
             "--limit-mm-per-prompt", json.dumps({"image": 1, "video": 0})]
    env = _env(tree=False)
    env["VLLM_CPU_KVCACHE_SPACE"] = str(args.kv_cache_gb)
    with open(log, "wb") as sink:
        proc = subprocess.Popen(serve, stdout=sink, stderr=subprocess.STDOUT, env=env, start_new_session=True)
    try:
        start_s = _wait_until_up(proc, port, log)
        model_args = (f"base_url=http://127.0.0.1:{port}/v1,model={SERVED_NAME},server=vllm,"
                      f"concurrency={args.batch_size},timeout=300")
        return _run_cli(args.hf_python, tmp / "served", "openai", model_args, args), start_s
    finally:
        stop_process_group(proc)


def _row(name: str, results: dict, start_s: float, actions: list, reference: list | None) -> dict:
    decide = results["profile"]["decide"]
    engine = decide.get("engine_metrics") or {}
    return {
        "row": name, "engine_start_s": start_s, "decisions": decide["calls"], "batches": decide["batches"],
        "decide_batch_s": decide["batch_seconds"],
        "decisions_per_s": decide["calls"] / decide["batch_seconds"] if decide["batch_seconds"] else None,
        "run_wall_s": results["_process_wall_s"], "prompt_tokens": decide["prompt_tokens"],
        "prefix_cached_tokens": decide["prefix_cached_tokens"],
        "latency_p50_s": decide["latency_s"]["p50"], "latency_kind": decide["latency_kind"],
        "engine_ttft_p50_s": (engine.get("ttft_s") or {}).get("p50"),
        "parse_failures": sum(results["calls"]["parse_failures"].values()),
        "actions_equal_hf": None if reference is None else
        sum(a == b for a, b in zip(actions, reference)) / max(len(reference), len(actions), 1),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--episodes", default="farm_1,farm_2,forest_1,forest_2,garden_1,garden_2,greenhouse_1,"
                                          "greenhouse_2,mountain_1,mountain_2,village_1,village_2")
    ap.add_argument("--batch_size", type=int, default=12, help="episodes stepped together (server: in flight)")
    ap.add_argument("--dtype", default="float32", choices=("float32", "bfloat16"))
    ap.add_argument("--max_pixels", type=int, default=57600)
    ap.add_argument("--kv_cache_gb", type=int, default=2, help="each vLLM engine's KV cache (CPU)")
    ap.add_argument("--hf_python", default=None, help="runs the hf row and the HTTP client (default .venv)")
    ap.add_argument("--vllm_python", default=None,
                    help="runs vLLM (default $TARAVLN_VLLM_PYTHON, else .venv-vllm)")
    ap.add_argument("--out", default=os.path.join(os.environ.get("OUT", str(HERE / "out")), "server_vs_inprocess.json"))
    args = ap.parse_args()
    args.hf_python = _python(args.hf_python, None, ".venv")
    args.vllm_python = _python(args.vllm_python, "TARAVLN_VLLM_PYTHON", ".venv-vllm")
    if not (Path(args.vllm_python).parent / "vllm").is_file():
        sys.exit(f"bench: no vLLM next to {args.vllm_python} (bash scripts/install_vllm_cpu.sh builds .venv-vllm)")
    shared = f"llm={MODEL},vlm={MODEL},max_pixels={args.max_pixels},dtype={args.dtype}"
    rows, t_start = [], time.monotonic()
    with tempfile.TemporaryDirectory() as name:
        tmp = Path(name)
        hf = _run_cli(args.hf_python, tmp / "hf", "hf", shared, args)
        reference = _actions(tmp / "hf")
        rows.append(_row("hf in-process", hf, hf["backends"]["navigator"]["models"]["vlm"]["load_s"], reference, None))
        vin = _run_cli(args.vllm_python, tmp / "vllm", "vllm", f"{shared},kv_cache_gb={args.kv_cache_gb}", args)
        rows.append(_row("vLLM in-process", vin, vin["backends"]["navigator"]["models"]["vlm"]["load_s"],
                         _actions(tmp / "vllm"), reference))
        served, start_s = _served_row(args, tmp)
        rows.append(_row("vLLM served", served, start_s, _actions(tmp / "served"), reference))
    base = rows[0]["decisions_per_s"]
    for r in rows:
        r["vs_hf"] = r["decisions_per_s"] / base if base and r["decisions_per_s"] else None
    in_process, served_rate = rows[1]["decisions_per_s"], rows[2]["decisions_per_s"]
    print(f"\n{MODEL} as every role, {args.dtype}, max_pixels={args.max_pixels}, --guided on, "
          f"{len(args.episodes.split(','))} demo episodes, batch {args.batch_size} (CPU: {os.cpu_count()} cores)")
    print(f"{'row':<16} {'start_s':>8} {'calls':>6} {'batches':>7} {'batch_s':>8} {'dec/s':>7} {'vs hf':>6} "
          f"{'wall_s':>7} {'cached':>7} {'same':>6}")
    for r in rows:
        same = "-" if r["actions_equal_hf"] is None else f"{r['actions_equal_hf']:.0%}"
        # a server's answers carry no per-request cache count (vLLM's usage has none by default)
        cached = f"{r['prefix_cached_tokens'] / r['prompt_tokens']:.0%}" if r["prefix_cached_tokens"] else "-"
        print(f"{r['row']:<16} {r['engine_start_s']:>8.1f} {r['decisions']:>6} {r['batches']:>7} "
              f"{r['decide_batch_s']:>8.2f} {r['decisions_per_s']:>7.1f} {r['vs_hf']:>5.2f}x {r['run_wall_s']:>7.1f} "
              f"{cached:>7} {same:>6}")
    if in_process and served_rate:
        print(f"vLLM in-process / served: {in_process / served_rate:.2f}x decisions/s")
    report = {"model": MODEL, "dtype": args.dtype, "max_pixels": args.max_pixels, "episodes": args.episodes,
              "batch_size": args.batch_size, "cpu_count": os.cpu_count(), "rows": rows,
              "in_process_vs_served": in_process / served_rate if in_process and served_rate else None,
              "total_s": time.monotonic() - t_start}
    write_report(args.out, report, f" ({report['total_s']:.0f} s)")


if __name__ == "__main__":
    main()
