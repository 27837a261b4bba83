# One image for every monoflight service (sim, autopilot_shim, companion, mocap, gcs).
# Built from the repository root: docker compose -f docker/compose.yaml build
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    MAVLINK20=1

# The source stays in /app: the services run from there (airframes/, scenarios/, cameras/
# and docker/autopilot_params.json are read relative to it).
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
