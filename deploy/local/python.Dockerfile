# The local stand-in for `python:3.11-slim` where no container registry can be reached: Debian
# bookworm's Python 3.11 in a venv at /opt/venv (first on PATH, so `python` and `pip` are the
# venv's), with CPU torch and numpy preinstalled from the wheel the build context carries.
# deploy/local/images.py builds it from a throwaway context holding:
#   ca-certificates.crt  the host's CA bundle: pip inside the build trusts what the host
#                        trusts (an egress proxy's CA included), nothing more
#   torch-*.whl          the CPU torch wheel of the host (DTCCL_TORCH_WHEEL)
ARG DEBIAN=localhost/debian-base
FROM ${DEBIAN}

ENV DEBIAN_FRONTEND=noninteractive LANG=C.UTF-8 PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1
RUN apt-get update \
    && apt-get install -y --no-install-recommends python3 python3-venv ca-certificates \
    && rm -rf /var/lib/apt/lists/* \
    && python3 -m venv /opt/venv
COPY ca-certificates.crt /etc/ssl/certs/dtccl-build-ca.crt
ENV PATH=/opt/venv/bin:$PATH PIP_CERT=/etc/ssl/certs/dtccl-build-ca.crt
COPY torch-*.whl /tmp/wheels/
RUN pip install /tmp/wheels/torch-*.whl numpy && rm -rf /tmp/wheels
