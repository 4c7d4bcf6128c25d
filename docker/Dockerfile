# syntax=docker/dockerfile:1
# taravln_local for a CUDA machine: the PyTorch image keeps its own CUDA build of torch (pinned below, so no
# extra can swap it for another build), and we add the package with the extras a GPU run uses.
# Exact commands: docker/README.md. Built from the repository root:
#   docker build -f docker/Dockerfile -t taravln_local:cuda .
# transformers 5 needs torch >= 2.6, so the base image must have at least that (BASE can be overridden).
ARG BASE=pytorch/pytorch:2.7.1-cuda12.8-cudnn9-runtime
FROM ${BASE}

ENV PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    HF_HOME=/cache/huggingface \
    TARAVLN_CACHE=/cache/taravln_local

WORKDIR /app

# 1. Dependencies only, listed from pyproject.toml: editing the code does not re-run these layers.
COPY pyproject.toml ./
COPY docker/requirements_from_pyproject.py ./docker/
RUN python -c "import torch, torchvision; print(f'torch=={torch.__version__}'); print(f'torchvision=={torchvision.__version__}')" \
        > /tmp/keep-torch.txt \
 && python docker/requirements_from_pyproject.py pyproject.toml hf,quant,openai,bertscore,guided,report > /tmp/requirements.txt \
 && pip install -c /tmp/keep-torch.txt -r /tmp/requirements.txt

# 2. The package itself; no dependency resolution (step 1 did it).
COPY README.md ./
COPY taravln_local ./taravln_local
COPY prompts ./prompts
COPY model_cards ./model_cards
RUN pip install --no-deps . && python -c "import taravln_local.eval.cli"

# 3. A non-root user; model weights and the demo set live on the /cache volume, outputs on /out.
RUN useradd --create-home --uid 1000 taravln \
 && mkdir -p /cache/huggingface /cache/taravln_local /out \
 && chown -R taravln:taravln /cache /out
USER 1000:1000
VOLUME ["/cache", "/out"]
WORKDIR /out

ENTRYPOINT ["python", "-m", "taravln_local.eval"]
CMD ["--help"]
