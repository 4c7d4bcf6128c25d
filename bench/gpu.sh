#!/usr/bin/env bash
# The GPU benchmark that needs no downloaded weights (bench/gpu.py): random-weight Qwen2.5-VL-7B and
# Qwen2.5-7B architectures in bf16, decisions/s and translations/s at batch 1/8/32/64, prefix reuse
# on/off, the matmul ceiling, and the full-A2A projection. Uses the machine's own torch/transformers;
# finishes within --budget_s (default 420 s) and lists what it skipped. Writes $OUT/gpu.json when OUT is set.
# Then the vLLM row (bench/gpu_vllm.py: the offline engine --model vllm runs, same architecture, dummy
# weights, batch 1/8/32/64; $OUT/gpu_vllm.json) where `import vllm` works -- with $VLLM_PYTHON, else the
# same interpreter -- and a line saying it skipped it where it does not.
#
#   bash bench/gpu.sh
#   bash bench/gpu.sh --batch_sizes 1,8,32 --budget_s 300      # options are gpu.py's
#   VLLM_PYTHON=/opt/vllm/bin/python bash bench/gpu.sh
set -euo pipefail
cd "$(dirname "$0")/.."
PY="${PYTHON:-python3}"
[ -x .venv/bin/python ] && [ -z "${PYTHON:-}" ] && PY=.venv/bin/python
export HF_HUB_OFFLINE=1 TRANSFORMERS_OFFLINE=1 TOKENIZERS_PARALLELISM=false
"$PY" bench/gpu.py "$@"
VPY="${VLLM_PYTHON:-$PY}"
if "$VPY" -c "import vllm" >/dev/null 2>&1; then
  "$VPY" bench/gpu_vllm.py
else
  echo "skipped: the vLLM row (vllm is not importable by $VPY; VLLM_PYTHON=<an interpreter with vLLM> names one)"
fi
