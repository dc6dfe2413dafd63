# syntax=docker/dockerfile:1
# FishDreamer Serving: HTTP + gRPC fisheye semantic completion on the embedded default weights.
#   CPU (default):  docker build -t fishdreamer-serving:cpu .
#   CUDA:           docker build --build-arg VARIANT=cuda -t fishdreamer-serving:cuda .
#                   docker run --gpus all -p 8000:8000 -p 50051:50051 fishdreamer-serving:cuda

ARG VARIANT=cpu
ARG CPU_BASE_IMAGE=python:3.11-slim-bookworm
# PyPI's torch wheel is the CUDA build and brings the CUDA libraries as nvidia-* wheels; the host's driver
# (NVIDIA Container Toolkit, `--gpus all`) is all it needs, so both variants share the locked Python 3.11.
ARG CUDA_BASE_IMAGE=python:3.11-slim-bookworm

# ---- one Python base per variant; builder and runtime share it so the venv's interpreter path holds
FROM ${CPU_BASE_IMAGE} AS base-cpu

FROM ${CUDA_BASE_IMAGE} AS base-cuda

# A stage alias picked by VARIANT, not a registry image, so there is no tag to pin.
# hadolint ignore=DL3006
FROM base-${VARIANT} AS base
ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PATH=/opt/venv/bin:$PATH

# ---- builder: a venv installed from the variant's lock (exact versions + hashes), then the project
FROM base AS builder
ARG VARIANT
# torch==2.13.0+cpu is on PyTorch's CPU index, not on PyPI; the lock's hash pins the exact file.
ARG TORCH_INDEX_CPU=https://download.pytorch.org/whl/cpu
SHELL ["/bin/sh", "-eux", "-c"]
RUN python3 -m venv /opt/venv
WORKDIR /src
COPY requirements/build.lock requirements/cpu.lock requirements/cuda.lock ./requirements/
# cpu.lock / cuda.lock: what `make lock` resolved; nothing is resolved here (--no-deps, hashes required).
RUN case "${VARIANT}" in \
      cpu|cuda) ;; \
      *) echo "VARIANT must be cpu or cuda, got '${VARIANT}'" >&2; exit 2 ;; \
    esac; \
    pip install --require-hashes --no-deps --only-binary :all: --extra-index-url "${TORCH_INDEX_CPU}" \
      -r requirements/build.lock -r "requirements/${VARIANT}.lock"
COPY pyproject.toml README.md ./
COPY model ./model
COPY service ./service
COPY proto ./proto
# client/: fishdreamer-client, which holds the gRPC stubs the server imports
COPY client ./client
RUN pip install --no-deps --no-build-isolation ./client . && pip check
# Fail the build, not the first request, when the wheel lost its embedded weights or demo page.
RUN python3 -c "import pathlib, model, service, fishdreamer_client.grpc_gen.fishdreamer_pb2_grpc; \
w = pathlib.Path(model.__file__).parent / 'weights' / 'default'; \
s = pathlib.Path(service.__file__).parent / 'static'; \
missing = [str(p) for p in (w / 'model.safetensors', w / 'config.json', s / 'index.html') if not p.is_file()]; \
assert not missing, f'not in the installed package: {missing}'"

# ---- runtime: the venv, the bundled sample frames, a non-root user
FROM base AS runtime
ARG VARIANT
LABEL org.opencontainers.image.title="fishdreamer-serving" \
      org.opencontainers.image.description="FishDreamer fisheye semantic completion over HTTP and gRPC" \
      org.opencontainers.image.licenses="Apache-2.0" \
      io.fishdreamer.variant="${VARIANT}"
# /out: the fleet client's output folder; a named volume mounted there takes this owner, so the user can write it.
RUN groupadd --system --gid 10001 fishdreamer \
 && useradd --system --uid 10001 --gid fishdreamer --create-home --home-dir /home/fishdreamer fishdreamer \
 && install -d -o fishdreamer -g fishdreamer /out
COPY --from=builder /opt/venv /opt/venv
# The fleet-client demo streams these over gRPC; writable so `fishdreamer batch` can put outputs beside them.
COPY --chown=fishdreamer:fishdreamer service/static/samples /samples
# Bind every interface inside the container; the ports are the service's defaults (service/core/settings.py).
ENV FISHDREAMER_HTTP_HOST=0.0.0.0 \
    FISHDREAMER_GRPC_HOST=0.0.0.0 \
    FISHDREAMER_HTTP_PORT=8000 \
    FISHDREAMER_GRPC_PORT=50051
USER 10001:10001
WORKDIR /home/fishdreamer
EXPOSE 8000 50051
# Ready = warmed up; reads the port (and HTTPS) from the service's own variables, so no curl is needed.
# HTTPS is probed unverified: it is loopback, and the certificate names the service, not 127.0.0.1.
HEALTHCHECK --interval=10s --timeout=5s --start-period=120s --retries=3 \
  CMD ["python3", "-c", "import os, ssl, urllib.request; tls = bool(os.environ.get('FISHDREAMER_HTTP_TLS_CERT')); urllib.request.urlopen(('https' if tls else 'http') + '://127.0.0.1:' + os.environ.get('FISHDREAMER_HTTP_PORT', '8000') + '/readyz', timeout=4, context=ssl._create_unverified_context() if tls else None)"]
ENTRYPOINT ["fishdreamer"]
CMD ["serve"]
