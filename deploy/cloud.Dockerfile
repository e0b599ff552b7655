# The cloud image: ingest, the CPU and gate Celery workers, the dashboard, the migrations.
# CPU torch (the GPU trainer uses trainer.Dockerfile). Build from the repository root:
#   docker build -f deploy/cloud.Dockerfile -t dtccl-cloud .
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1 \
    DTCCL_DATA_DIR=/var/lib/dtccl
RUN useradd --create-home --uid 10001 dtccl && mkdir -p /var/lib/dtccl \
    && chown dtccl /var/lib/dtccl
WORKDIR /app
RUN pip install --index-url https://download.pytorch.org/whl/cpu "torch>=2.2"
COPY pyproject.toml README.md ./
COPY dtccl ./dtccl
COPY services ./services
COPY edge_agent ./edge_agent
RUN pip install .
USER dtccl
EXPOSE 8000 8100
CMD ["python", "-m", "services.pipeline", "ingest", "--host", "0.0.0.0", "--port", "8000"]
