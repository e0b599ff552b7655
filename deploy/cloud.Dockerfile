# The cloud image: ingest, the CPU and gate Celery workers, the dashboard, the migrations.
# CPU torch (the GPU trainer uses trainer.Dockerfile). Build from the repository root:
#   docker build -f deploy/cloud.Dockerfile -t dtccl-cloud .
# BASE: any image with Python 3.11 whose `python` / `pip` come first on PATH; where no registry
# can be reached, deploy/compose.local.yml points it at localhost/dtccl-python (torch inside).
ARG BASE=python:3.11-slim
FROM ${BASE}
ARG TORCH_INDEX=https://download.pytorch.org/whl/cpu

ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1
RUN useradd --create-home --uid 10001 dtccl
WORKDIR /app
# A torch already in BASE satisfies this without a download.
RUN pip install --index-url ${TORCH_INDEX} "torch>=2.2"
# The dependencies before the code, so that a code change rebuilds from the COPY below
# and not from the downloads (the same lines as edge.Dockerfile: the layers are shared).
COPY pyproject.toml README.md ./
RUN python -c "import tomllib; print('\n'.join(tomllib.load(open('pyproject.toml', 'rb'))['project']['dependencies']))" > /tmp/requirements.txt \
    && pip install -r /tmp/requirements.txt && rm /tmp/requirements.txt
COPY dtccl ./dtccl
COPY services ./services
COPY edge_agent ./edge_agent
COPY dtccl_cli ./dtccl_cli
RUN pip install --no-deps . && rm -rf build *.egg-info
ENV DTCCL_DATA_DIR=/var/lib/dtccl
RUN mkdir -p /var/lib/dtccl && chown dtccl /var/lib/dtccl
USER dtccl
EXPOSE 8000 8100
CMD ["python", "-m", "services.pipeline", "ingest", "--host", "0.0.0.0", "--port", "8000"]
