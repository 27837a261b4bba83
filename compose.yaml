# `docker compose up` here runs the stack defined in docker/compose.yaml.
include:
  - docker/compose.yaml
