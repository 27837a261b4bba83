# monoflight SITL in containers: docker compose -f docker/compose.yaml up
# (or `docker compose up` at the repository root, whose compose.yaml includes this file).
#
#   sim  --TCP 4560 (HIL lockstep)-->  autopilot_shim  <--UDP 14580 (onboard)-- companion
#    |  sync 4561 <---------------------------------------------------------------/   |
#    +-- camera frames --> zenohd (tcp 7447) <-- fleet/1/** telemetry ----------------+
#                             \--> dashboard (gcs dashboard)
#   autopilot_shim's GCS link (UDP 18570) is published on the host as UDP 14550.
#
# Every service but the router runs the one image built from docker/Dockerfile. Containers
# reach each other by service name. The autopilot answers whoever talks to it on a link (as
# PX4 does), so its own --onboard-remote / --gcs-remote are left on numeric loopback
# addresses: the companion, QGroundControl and gcs become its peers by sending first (it
# would resolve a service name again for every datagram it sends).
name: monoflight

x-monoflight: &monoflight
  image: monoflight:latest
  build:
    context: ..
    dockerfile: docker/Dockerfile
  init: true
  restart: on-failure

services:
  zenohd:
    image: eclipse/zenoh:1.10.2  # the router; same release as the image's eclipse-zenoh
    command: ["-c", "/etc/zenoh/zenohd.json5"]
    volumes:
      - ./zenohd.json5:/etc/zenoh/zenohd.json5:ro
    ports:
      - "7447:7447/tcp"  # Zenoh clients on the host: --zenoh-connect tcp/127.0.0.1:7447
    restart: on-failure

  sim:
    <<: *monoflight
    command: ["python", "-m", "sim", "--host", "0.0.0.0", "--hil-port", "4560",
              "--sync-port", "4561", "--sync-clients", "1", "--speed", "1",
              "--camera", "cameras/downward_fov150.json",
              "--zenoh-connect", "tcp/zenohd:7447", "--connect-timeout", "300"]
    depends_on: [zenohd]

  autopilot_shim:
    <<: *monoflight
    command: ["python", "-m", "autopilot_shim", "--params", "docker/autopilot_params.json",
              "--sim", "sim:4560",
              "--onboard-bind", "0.0.0.0:14580", "--onboard-remote", "127.0.0.1:14540",
              "--gcs-bind", "0.0.0.0:18570", "--gcs-remote", "127.0.0.1:14550",
              "--tlog", "/data/flight.tlog", "--connect-timeout", "300"]
    ports:
      - "14550:18570/udp"  # QGroundControl, MAVProxy, gcs on the host: 127.0.0.1:14550
    volumes:
      - logs:/data
    depends_on: [sim]

  companion:
    <<: *monoflight
    command: ["python", "-m", "companion", "--autopilot", "autopilot_shim:14580",
              "--bind", "0.0.0.0:14540", "--sync", "sim:4561",
              "--camera", "zenoh", "--calib", "cameras/downward_fov150.json",
              "--zenoh-mode", "client", "--zenoh-connect", "tcp/zenohd:7447"]
    depends_on: [zenohd, sim, autopilot_shim]

  dashboard:
    <<: *monoflight
    command: ["gcs", "dashboard", "--refresh-hz", "2",
              "--zenoh-mode", "client", "--zenoh-connect", "tcp/zenohd:7447"]
    tty: true  # a live terminal view: docker compose attach dashboard
    stdin_open: true
    depends_on: [zenohd]

  # Instead of the companion (its camera pipeline), the motion-capture stand-in:
  #   docker compose -f docker/compose.yaml --profile mocap up sim autopilot_shim mocap
  mocap:
    <<: *monoflight
    profiles: ["mocap"]
    command: ["python", "-m", "sitl.mocap", "--sync", "sim:4561",
              "--autopilot", "autopilot_shim:14580"]
    depends_on: [sim, autopilot_shim]

volumes:
  logs: {}
