# The same stack on a host with no container registry (CI runs it under rootful Podman; see
# deploy/README.md): every image is built here from localhost/debian-base, made with
# debootstrap (deploy/local/images.py). Use it on top of the main file:
#   docker compose -f docker-compose.yml -f deploy/compose.local.yml ...
# What changes, and only this:
# - redis, db: Debian's redis-server and postgresql instead of the official Alpine images;
# - zenoh: no eclipse/zenoh image without a registry, so the router is this package's own
#   zenoh (`python -m dtccl.protocol.router`, the same eclipse-zenoh the services link), with
#   the same generated config and certificates;
# - the Python images build FROM localhost/dtccl-python (Debian's Python 3.11, CPU torch);
# - trainer: no GPU here, so the cloud image trains on the CPU;
# - depends_on waits only for "started" / "completed": Podman without systemd runs no
#   healthchecks, and Compose would wait on "healthy" forever. Every service connects with
#   retries instead (migrate --wait, Celery's broker retries, the Zenoh link's reconnects).
x-cloud-build: &cloud-build
  context: .
  dockerfile: deploy/cloud.Dockerfile
  args: { BASE: localhost/dtccl-python }

services:
  redis:
    image: localhost/dtccl-redis:latest
    build: { context: ., dockerfile: deploy/local/redis.Dockerfile }

  db:
    image: localhost/dtccl-postgres:latest
    build: { context: ., dockerfile: deploy/local/postgres.Dockerfile }

  zenoh:
    image: localhost/dtccl-cloud:latest
    command: ["python", "-m", "dtccl.protocol.router", "-c", "/etc/zenoh/router.json5"]

  migrate:
    image: localhost/dtccl-cloud:latest
    build: *cloud-build
    depends_on: !override
      db: { condition: service_started }

  bootstrap:
    image: localhost/dtccl-cloud:latest
    build: *cloud-build

  ingest:
    image: localhost/dtccl-cloud:latest
    build: *cloud-build
    depends_on: !override
      redis: { condition: service_started }
      db: { condition: service_started }
      bootstrap: { condition: service_completed_successfully }
      zenoh: { condition: service_started }

  worker-cpu:
    image: localhost/dtccl-cloud:latest
    build: *cloud-build
    depends_on: &after-bootstrap !override
      redis: { condition: service_started }
      db: { condition: service_started }
      bootstrap: { condition: service_completed_successfully }

  trainer:
    image: localhost/dtccl-cloud:latest
    build: *cloud-build
    depends_on: *after-bootstrap
    deploy: !reset {}

  gate:
    image: localhost/dtccl-cloud:latest
    build: *cloud-build
    depends_on: *after-bootstrap

  dashboard:
    image: localhost/dtccl-cloud:latest
    build: *cloud-build
    depends_on: *after-bootstrap

  bus-01: &bus
    image: localhost/dtccl-edge:latest
    build: { context: ., dockerfile: deploy/edge.Dockerfile, args: { BASE: localhost/dtccl-python } }

  bus-02: *bus
  bus-03: *bus
