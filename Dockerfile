# One image for every TeLL-Drive service; docker-compose.yml picks the service by its command
# (`telldrive serve NAME --host 0.0.0.0 --port P`, the same command `telldrive up` runs).
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

# torch first, pinned, from the CPU index: a bare `torch` would pull a multi-GB CUDA build.
RUN pip install torch==2.13.0 --index-url https://download.pytorch.org/whl/cpu

WORKDIR /src
COPY pyproject.toml README.md ./
COPY telldrive ./telldrive
COPY services ./services
# No `baselines` extra: no service imports Stable-Baselines3 (telldrive experiment does).
# The ray extra: the compose file's `ray` profile runs this image as Ray head and workers, and
# the trainer's runs drive them with `--backend ray` (docs/scaling.md).
RUN pip install ".[ray,video]" && rm -rf /src

RUN useradd --create-home --uid 1000 telldrive \
    && mkdir -p /data/models /data/runs && chown -R telldrive:telldrive /data
# The simulator's numba kernels compiled at build time into a cache the service user owns (the
# installed package is read-only to it), so that no run or request compiles them (~20 s).
ENV NUMBA_CACHE_DIR=/opt/telldrive/numba-cache
RUN mkdir -p $NUMBA_CACHE_DIR && chown telldrive:telldrive $NUMBA_CACHE_DIR
USER telldrive
WORKDIR /data
RUN telldrive kernels
VOLUME ["/data"]

CMD ["telldrive", "--help"]
