# A fake bus: the edge agent driving the simulator (`python -m edge_agent`, settings DTCCL_*).
# Build from the repository root:  docker build -f deploy/edge.Dockerfile -t dtccl-edge .
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1
RUN useradd --create-home --uid 10001 dtccl
WORKDIR /app
RUN pip install --index-url https://download.pytorch.org/whl/cpu "torch>=2.2"
COPY pyproject.toml README.md ./
COPY dtccl ./dtccl
COPY services ./services
COPY edge_agent ./edge_agent
RUN pip install .
USER dtccl
WORKDIR /home/dtccl
CMD ["python", "-m", "edge_agent"]
