#!/usr/bin/env bash
# The GPU benchmark that needs no downloaded weights (bench/gpu.py): random-weight Qwen2.5-VL-7B and
# Qwen2.5-7B architectures in bf16, decisions/s and translations/s at batch 1/8/32/64, prefix reuse
# on/off, the matmul ceiling, and the full-A2A projection. Uses the machine's own torch/transformers;
# finishes within --budget_s (default 420 s) and lists what it skipped. Writes $OUT/gpu.json when OUT is set.
#
#   bash bench/gpu.sh
#   bash bench/gpu.sh --batch_sizes 1,8,32 --budget_s 300
set -euo pipefail
cd "$(dirname "$0")/.."
PY="${PYTHON:-python3}"
[ -x .venv/bin/python ] && [ -z "${PYTHON:-}" ] && PY=.venv/bin/python
export HF_HUB_OFFLINE=1 TRANSFORMERS_OFFLINE=1 TOKENIZERS_PARALLELISM=false
exec "$PY" bench/gpu.py "$@"
