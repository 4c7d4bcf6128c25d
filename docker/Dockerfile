# A CUDA image for a GPU workstation: the pytorch base keeps its CUDA torch, we add the rest.
# (Not built in this project's CI: its machines have no Docker engine.)
#   docker build -f docker/Dockerfile -t taravln_local .
#   docker run --gpus all -v /data/A2A:/data/A2A -v $PWD/out:/app/out -v ~/.cache/huggingface:/root/.cache/huggingface \
#     taravln_local run --dataset /data/A2A --output_path out/tara \
#     --model hf --model_args vlm=qwen2.5-vl-7b-instruct,llm=qwen2.5-7b-instruct,dtype=bfloat16
FROM pytorch/pytorch:2.5.1-cuda12.4-cudnn9-runtime
WORKDIR /app
COPY pyproject.toml README.md ./
COPY taravln_local ./taravln_local
COPY prompts ./prompts
COPY model_cards ./model_cards
RUN pip install --no-cache-dir ".[hf,quant,openai,bertscore,guided]"
ENTRYPOINT ["python", "-m", "taravln_local.eval"]
