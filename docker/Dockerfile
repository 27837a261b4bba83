# One image for every monoflight service (sim, autopilot_shim, companion, mocap, gcs).
# Built from the repository root: docker compose -f docker/compose.yaml build
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    MAVLINK20=1

# `pip install .` installs the packages with their data (airframes and scenarios inside
# sim, the JSON Schemas in wire, the default camera in vision), so `sitl run --scenario
# scenarios/hover_indoor.json` works from any directory. The source also stays in /app, the
# services' working directory: compose.yaml's commands name cameras/downward_fov150.json and
# docker/autopilot_params.json relative to it.
WORKDIR /app
COPY . /app
RUN pip install . \
    && useradd --create-home --uid 1000 monoflight \
    && mkdir -p /data \
    && chown monoflight /data
USER monoflight

# Logs (the autopilot's .tlog) go to /data; compose mounts a volume there.
VOLUME ["/data"]
CMD ["gcs", "--help"]
