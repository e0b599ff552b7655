# A fake bus: the edge agent driving the simulator (`python -m edge_agent`, settings DTCCL_*).
# Build from the repository root:  docker build -f deploy/edge.Dockerfile -t dtccl-edge .
# BASE and TORCH_INDEX: as in cloud.Dockerfile.
ARG BASE=python:3.11-slim
FROM ${BASE}
ARG TORCH_INDEX=https://download.pytorch.org/whl/cpu

ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1
RUN useradd --create-home --uid 10001 dtccl
WORKDIR /app
RUN pip install --index-url ${TORCH_INDEX} "torch>=2.2"
COPY pyproject.toml README.md ./
RUN python -c "import tomllib; print('\n'.join(tomllib.load(open('pyproject.toml', 'rb'))['project']['dependencies']))" > /tmp/requirements.txt \
    && pip install -r /tmp/requirements.txt && rm /tmp/requirements.txt
COPY dtccl ./dtccl
COPY services ./services
COPY edge_agent ./edge_agent
COPY dtccl_cli ./dtccl_cli
RUN pip install --no-deps . && rm -rf build *.egg-info
USER dtccl
WORKDIR /home/dtccl
CMD ["python", "-m", "edge_agent"]
