# qg-dist image: head, CPU workers, GPU workers and job submitters all run this one image.
#   docker build -t ghcr.io/qg-dist/qg-dist:0.1.0 -f deploy/Dockerfile .
# (image name and Ray version: qg_dist/distributed/deploy.py; tests/test_deploy.py checks they agree)
ARG RAY_IMAGE=rayproject/ray:2.61.0-py311-gpu
FROM ${RAY_IMAGE}

WORKDIR /home/ray/qg-dist
# torch first (CUDA build from PyPI; for CPU-only images pass --build-arg TORCH_SPEC with the CPU index)
ARG TORCH_SPEC="torch==2.13.0"
RUN pip install --no-cache-dir "${TORCH_SPEC}"
COPY --chown=ray:users pyproject.toml README.md ./
COPY --chown=ray:users qg_dist ./qg_dist
COPY --chown=ray:users jobs ./jobs
COPY --chown=ray:users configs ./configs
# s3fs: tile stores on object storage (s3:// URLs through fsspec)
RUN pip install --no-cache-dir ".[ray,store,torch,segment]" s3fs

ENV RAY_AUTH_MODE=token \
    QG_MODELS_DIR=/models \
    PYTHONUNBUFFERED=1
