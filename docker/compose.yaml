# One model (or two) served by vLLM, and the evaluation pointed at it: for models larger than one GPU
# (tensor parallel) and for many concurrent episodes. Exact commands and variables: docker/README.md.
#
#   A2A_DATASET=/data/A2A docker compose -f docker/compose.yaml up --build --abort-on-container-exit evaluation
#
# The navigator server also serves the translator and the subtask list (one model, both roles) unless the
# `translator` profile starts a second server (TRANSLATOR_MODEL) and EVAL_LLM_ARGS points the run at it.
# The evaluation starts only once the servers answer /health; weights, the BERTScore encoder and the demo
# set are cached on the `models` volume, so the second `up` downloads nothing.

x-vllm: &vllm
  image: ${VLLM_IMAGE:-vllm/vllm-openai:latest}
  ipc: host  # vLLM's workers share tensors through /dev/shm
  environment:
    HF_HOME: /cache/huggingface
    HF_TOKEN: ${HF_TOKEN:-}
  volumes:
    - models:/cache
  restart: unless-stopped

services:
  navigator:
    <<: *vllm
    command: >
      --model ${NAVIGATOR_MODEL:-Qwen/Qwen2.5-VL-7B-Instruct}
      --tensor-parallel-size ${NAVIGATOR_TP:-1}
      --max-model-len ${NAVIGATOR_MAX_LEN:-32768}
      --limit-mm-per-prompt '{"image":1}'
      --port 8000
    deploy:
      resources:
        reservations:
          devices:
            - driver: nvidia
              count: ${NAVIGATOR_TP:-1}
              capabilities: [gpu]
    healthcheck:
      test: ["CMD", "python3", "-c", "import urllib.request; urllib.request.urlopen('http://localhost:8000/health', timeout=5)"]
      interval: 15s
      timeout: 10s
      retries: 5
      start_period: 30m  # the first start downloads the weights

  translator:
    <<: *vllm
    profiles: [translator]
    command: >
      --model ${TRANSLATOR_MODEL:-Qwen/Qwen2.5-7B-Instruct}
      --tensor-parallel-size ${TRANSLATOR_TP:-1}
      --port 8000
    deploy:
      resources:
        reservations:
          devices:
            - driver: nvidia
              count: ${TRANSLATOR_TP:-1}
              capabilities: [gpu]
    healthcheck:
      test: ["CMD", "python3", "-c", "import urllib.request; urllib.request.urlopen('http://localhost:8000/health', timeout=5)"]
      interval: 15s
      timeout: 10s
      retries: 5
      start_period: 30m

  evaluation:
    build:
      context: ..
      dockerfile: docker/Dockerfile
    image: taravln_local:cuda
    depends_on:
      navigator:
        condition: service_healthy
      translator:
        condition: service_healthy
        required: false  # only when the translator profile runs it
    volumes:
      - ${A2A_DATASET:-./A2A}:/data:ro
      - ${OUTPUT_DIR:-./out}:/out
      - models:/cache
    environment:
      HF_TOKEN: ${HF_TOKEN:-}
    command: >
      run --dataset /data --output_path /out/${RUN_NAME:-tara}
      --model openai
      --model_args base_url=http://navigator:8000/v1,vlm=${NAVIGATOR_MODEL:-Qwen/Qwen2.5-VL-7B-Instruct},llm=${NAVIGATOR_MODEL:-Qwen/Qwen2.5-VL-7B-Instruct},server=vllm,concurrency=${CONCURRENCY:-16}
      --batch_size ${BATCH_SIZE:-16}
      ${EVAL_LLM_ARGS:-}
      ${EVAL_ARGS:-}

volumes:
  models: {}
