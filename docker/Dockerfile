# phasedna HTTP service: API + descriptor workers on SQLite at /data (or on PostgreSQL, see
# compose.yaml's postgres profile).
# Build from the repository root:  docker build -f docker/Dockerfile -t phasedna .
# or with compose:                  docker compose -f docker/compose.yaml up --build
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

WORKDIR /app
RUN useradd --create-home --uid 10001 --user-group phasedna \
    && mkdir -p /data \
    && chown phasedna:phasedna /data

COPY pyproject.toml README.md LICENSE ./
COPY solver ./solver
COPY service ./service
# The Makefile's non-development install, without -e (the image keeps no checkout to edit).
# EXTRAS names optional dependency groups, e.g. --build-arg EXTRAS=postgres for PostgreSQL.
ARG EXTRAS=""
RUN python -m pip install --progress-bar on --no-input ".${EXTRAS:+[$EXTRAS]}"

USER phasedna
ENV PHASEDNA_DATABASE_URL=sqlite:////data/phasedna.db \
    PHASEDNA_HOST=0.0.0.0 \
    PHASEDNA_PORT=8000
VOLUME ["/data"]
EXPOSE 8000

HEALTHCHECK --interval=30s --timeout=5s --start-period=30s --retries=3 \
    CMD python -c "import os, sys, urllib.request; url = 'http://127.0.0.1:%s/healthz' % os.environ.get('PHASEDNA_PORT', '8000'); sys.exit(0 if urllib.request.urlopen(url, timeout=4).status == 200 else 1)"

STOPSIGNAL SIGTERM
CMD ["phasedna", "serve"]
