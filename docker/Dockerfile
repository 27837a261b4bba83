# One image for every monoflight service (sim, autopilot_shim, companion, mocap, gcs, and the
# Zenoh router). Built from the repository root: `docker compose build`, or
# `scripts/docker-build` (which also makes the base on a machine without Docker Hub).
#
# BASE: any image with Python 3.11 and its venv module. The default is Docker Hub's
# python:3.11-slim; `scripts/docker-base` makes monoflight-base:bookworm from the Debian
# mirror alone (debootstrap, Debian's python3 3.11) for a machine that cannot reach Docker Hub.
ARG BASE=python:3.11-slim
FROM ${BASE}

# Build-time only, never stored in a layer as a file: PIP_INDEX_URL (another package index)
# and PIP_EXTRA_CA_PEM (PEM text of the certificate authorities a TLS-inspecting proxy
# between the build and the index signs with; public certificates, not keys). Both are
# visible in `docker history` as any build argument is, so pass no credentials in them.
ARG PIP_INDEX_URL=
ARG PIP_EXTRA_CA_PEM=

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    MAVLINK20=1 \
    NUMBA_CACHE_DIR=/opt/numba-cache \
    PATH=/opt/venv/bin:$PATH

# The project installs into a venv (Debian's own python3 refuses system-wide pip, PEP 668)
# through its lock, as `make` does: PIP_CONSTRAINT=constraints.txt pins every package, pip,
# setuptools and wheel included, so the image has the versions CI tested. First the runtime
# dependencies that pyproject.toml declares (a layer that only a change of pyproject.toml or
# the lock rebuilds), then the project itself, offline. `pip install .` installs the
# packages with their data (airframes, scenarios, schemas, the default camera). The source
# also stays in /app, the services' working directory: compose.yaml's commands name
# cameras/downward_fov150.json, docker/autopilot_params.json and docker/zenoh_router.py
# relative to it.
WORKDIR /app
COPY pyproject.toml constraints.txt /app/
RUN set -eu; \
    if [ -z "$PIP_INDEX_URL" ]; then unset PIP_INDEX_URL; fi; \
    if [ -n "$PIP_EXTRA_CA_PEM" ]; then \
        cat /etc/ssl/certs/ca-certificates.crt > /tmp/pip-ca.pem; \
        printf '%s\n' "$PIP_EXTRA_CA_PEM" >> /tmp/pip-ca.pem; \
        export PIP_CERT=/tmp/pip-ca.pem; \
    fi; \
    python3 -m venv /opt/venv; \
    export PIP_CONSTRAINT=/app/constraints.txt; \
    pip install -q --upgrade pip setuptools wheel; \
    python -c "import tomllib; print(*tomllib.load(open('pyproject.toml', 'rb'))['project']['dependencies'], sep=chr(10))" > /tmp/requirements.txt; \
    pip install -q -r /tmp/requirements.txt; \
    rm -f /tmp/pip-ca.pem /tmp/requirements.txt
COPY . /app
RUN set -eu; \
    PIP_CONSTRAINT=/app/constraints.txt pip install -q --no-index --no-deps --no-build-isolation .; \
    rm -rf /app/build /app/*.egg-info; \
    pip check; \
    python -c "import zenoh, cv2, jsbsim, pymavlink, sim, companion, autopilot_shim, gcs_cli"; \
    python -m sim.realism_kernels; \
    useradd --create-home --uid 1000 monoflight; \
    mkdir -p /data; \
    chown monoflight /data; \
    chown -R monoflight "$NUMBA_CACHE_DIR"
USER monoflight

# Logs (the autopilot's .tlog, the sim's truth record) go to /data; compose mounts a volume.
VOLUME ["/data"]
CMD ["gcs", "--help"]
