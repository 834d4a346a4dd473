# holoplan service image.
#
# Builds on any Debian-based image with python3 and its venv module: the official
# python slim image by default, or a local debootstrap'd base (python3, python3-venv):
#   buildah bud --format docker --build-arg BASE_IMAGE=localhost/pybase:bookworm -t holoplan .
# Only python3 and pip run at build time, inside a venv at /opt/venv.
ARG BASE_IMAGE=python:3.11-slim
FROM ${BASE_IMAGE}

ENV PYTHONDONTWRITEBYTECODE=1 \
    OPENBLAS_NUM_THREADS=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PATH=/opt/venv/bin:$PATH

RUN python3 -m venv /opt/venv

WORKDIR /src

# Dependencies first, pinned by the lock file, in their own layer, so a code change
# does not reinstall them.
COPY pyproject.toml README.md requirements.lock ./
RUN python3 -m pip install -r requirements.lock

COPY planner/ planner/
COPY service/ service/
# The compiled kernels' cache, built here so the first request is as fast as the next
# (numba keys it on this CPU, Python, numba and the planner's sources: a different host
# CPU recompiles at startup, slower but correct). Owned by the unprivileged user below:
# numba uses a cache directory only if it can write there.
ENV HOLOPLAN_NUMBA_CACHE_DIR=/opt/numba-cache
RUN python3 -m pip install --no-deps . \
    && cd / && rm -rf /src \
    && python3 -c "from service.planning import warm_up; print(f'kernels compiled in {warm_up():.1f} s')" \
    && chmod -R a+rX /opt/numba-cache

# An unprivileged user owning the plan store.
RUN useradd --system --uid 10001 --user-group --home-dir /data --no-create-home holoplan \
    && mkdir -p /data/plans \
    && chown -R holoplan:holoplan /data /opt/numba-cache

WORKDIR /data
USER holoplan

ENV HOLOPLAN_HOST=0.0.0.0 \
    HOLOPLAN_PORT=8000 \
    HOLOPLAN_STORE_PATH=/data/plans

EXPOSE 8000

# stdlib only: no curl in the image. urlopen raises (exit 1) on a refused connection or non-2xx.
HEALTHCHECK --interval=30s --timeout=5s --start-period=15s --retries=3 \
    CMD ["python3", "-c", "import os, urllib.request; urllib.request.urlopen('http://127.0.0.1:%s/healthz' % os.environ.get('HOLOPLAN_PORT', '8000'), timeout=4)"]

CMD ["python3", "-m", "service"]
