# A study worker (and the dashboard) for CUDA GPU hosts: the CUDA build of the torch release the
# project pins, the package with its database drivers, and the swiftdiff-study entry point.
# The host needs the NVIDIA driver and the NVIDIA Container Toolkit; the CUDA libraries come with
# the torch wheel. Build from the repository root:
#     docker build -f docker/Dockerfile -t swiftdiff .
FROM python:3.11-slim

ARG TORCH_VERSION=2.13.0
ARG TORCH_INDEX=https://download.pytorch.org/whl/cu128

ENV PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1

WORKDIR /opt/swiftdiff
# torch first, from the CUDA index: with it installed, the project's torch range needs nothing more
RUN pip install "torch==${TORCH_VERSION}" --index-url "${TORCH_INDEX}"
COPY pyproject.toml README.md ./
COPY swiftdiff ./swiftdiff
COPY studies ./studies
RUN pip install ".[postgresql,mysql,s3]"

# Teachers, artifacts, logs and locks live under the home; mount one shared volume there.
VOLUME /data
ENV SWIFTDIFF_HOME=/data
ENTRYPOINT ["swiftdiff-study"]
CMD ["--help"]
