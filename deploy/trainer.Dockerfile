# The GPU trainer: a Celery worker on the `train` queue with CUDA torch. Run it with
# `--pool=solo` (CUDA does not survive a forked pool). Build from the repository root:
#   docker build -f deploy/trainer.Dockerfile -t dtccl-trainer .
FROM nvidia/cuda:12.4.1-runtime-ubuntu22.04

ENV DEBIAN_FRONTEND=noninteractive PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 DTCCL_DATA_DIR=/var/lib/dtccl
RUN apt-get update && apt-get install -y --no-install-recommends software-properties-common \
    && add-apt-repository -y ppa:deadsnakes/ppa && apt-get update \
    && apt-get install -y --no-install-recommends python3.11 python3.11-venv \
    && rm -rf /var/lib/apt/lists/* \
    && python3.11 -m venv /opt/venv
ENV PATH=/opt/venv/bin:$PATH
RUN useradd --create-home --uid 10001 dtccl && mkdir -p /var/lib/dtccl \
    && chown dtccl /var/lib/dtccl
WORKDIR /app
RUN pip install --index-url https://download.pytorch.org/whl/cu124 "torch>=2.2"
COPY pyproject.toml README.md ./
COPY dtccl ./dtccl
COPY services ./services
COPY edge_agent ./edge_agent
COPY dtccl_cli ./dtccl_cli
RUN pip install .
USER dtccl
CMD ["celery", "-A", "services.pipeline.worker", "worker", "-Q", "train", "--pool=solo", \
     "--concurrency=1", "-n", "trainer@%h", "-l", "INFO"]
