# The DTCCL stack: Redis (broker + results), PostgreSQL (registry), the Zenoh router,
# ingest, CPU workers (replay, augment), a GPU trainer, the gate worker, the dashboard and
# three fake buses. How to run it: deploy/README.md. Settings are DTCCL_* variables
# (services/pipeline/config.py); the secrets come from the environment or a .env file
# (deploy/env.example), never from this file.
name: dtccl

x-cloud-env: &cloud-env
  DTCCL_DATA_DIR: /var/lib/dtccl
  DTCCL_DATABASE_URL: postgresql+psycopg://dtccl:${DTCCL_POSTGRES_PASSWORD:?set DTCCL_POSTGRES_PASSWORD (see deploy/env.example)}@db:5432/dtccl
  # Redis asks for a password (no default; URL-safe: `openssl rand -hex 32`).
  DTCCL_BROKER_URL: redis://:${DTCCL_REDIS_PASSWORD:?set DTCCL_REDIS_PASSWORD (see deploy/env.example)}@redis:6379/0
  DTCCL_RESULT_BACKEND: redis://:${DTCCL_REDIS_PASSWORD:?set DTCCL_REDIS_PASSWORD (see deploy/env.example)}@redis:6379/1
  # Longer than the longest task (a training run): Redis hands an unacked task to another
  # worker after this long (docs/PIPELINE.md).
  DTCCL_VISIBILITY_TIMEOUT_S: "14400"
  DTCCL_MIGRATE_ON_START: "false" # the `migrate` service does it once
  DTCCL_TRAIN_MIN_CLIPS: ${DTCCL_TRAIN_MIN_CLIPS:-8}
  # Mutual TLS to the router; each service mounts its own identity (dtccl fleet enroll) here.
  DTCCL_ZENOH_CONNECT: tls/zenoh:7447
  DTCCL_ZENOH_TLS_DIR: /etc/dtccl/tls

x-cloud: &cloud
  image: dtccl-cloud:latest
  build: { context: ., dockerfile: deploy/cloud.Dockerfile }
  environment: *cloud-env
  volumes:
    - dtccl-data:/var/lib/dtccl # the object store and unpacked policies, shared
  restart: unless-stopped

x-after-bootstrap: &after-bootstrap
  redis: { condition: service_healthy }
  db: { condition: service_healthy }
  bootstrap: { condition: service_completed_successfully }

x-bus: &bus
  image: dtccl-edge:latest
  build: { context: ., dockerfile: deploy/edge.Dockerfile }
  command: ["python", "-m", "edge_agent"]
  depends_on: [zenoh]
  restart: unless-stopped

services:
  redis:
    image: redis:7.4-alpine
    # No eviction: a broker that drops keys loses tasks. AOF: queued tasks survive a restart.
    # The password from the environment, not the command line (`ps` shows that).
    command: ["sh", "-c", "exec redis-server --maxmemory-policy noeviction --appendonly yes --requirepass \"$$REDISCLI_AUTH\""]
    environment:
      REDISCLI_AUTH: ${DTCCL_REDIS_PASSWORD:?set DTCCL_REDIS_PASSWORD (see deploy/env.example)}
    volumes: [redis-data:/data]
    healthcheck:
      test: ["CMD", "redis-cli", "ping"] # redis-cli reads REDISCLI_AUTH
      interval: 5s
      retries: 10
    restart: unless-stopped

  db:
    image: postgres:16-alpine
    environment:
      POSTGRES_USER: dtccl
      POSTGRES_DB: dtccl
      POSTGRES_PASSWORD: ${DTCCL_POSTGRES_PASSWORD:?set DTCCL_POSTGRES_PASSWORD (see deploy/env.example)}
    volumes: [db-data:/var/lib/postgresql/data]
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U dtccl -d dtccl"]
      interval: 5s
      retries: 10
    restart: unless-stopped

  zenoh:
    # The same zenoh as the Python side's eclipse-zenoh (tests/test_compose.py checks it).
    image: eclipse/zenoh:1.10.2
    command: ["-c", "/etc/zenoh/router.json5"]
    volumes:
      # Generated: dtccl fleet router-config (mutual TLS, access control of the roster).
      - ${DTCCL_ROUTER_CONFIG:-./deploy/zenoh/router.json5}:/etc/zenoh/router.json5:ro
      - ${DTCCL_PKI_DIR:-./deploy/pki}/router:/etc/zenoh/certs:ro
    ports: ["7447:7447"]
    restart: unless-stopped

  migrate:
    <<: *cloud
    command: ["python", "-m", "services.registry", "migrate", "--wait", "120"]
    depends_on:
      db: { condition: service_healthy }
    restart: "no"

  bootstrap:
    <<: *cloud
    # The base policy becomes version 1 and champion (idempotent).
    command: ["python", "-m", "services.pipeline", "bootstrap"]
    depends_on:
      migrate: { condition: service_completed_successfully }
    restart: "no"

  ingest:
    <<: *cloud
    # REST (POST /clips) and the Zenoh clip bridge (dtccl/fleet/*/clips/*) in one process.
    command: ["python", "-m", "services.pipeline", "ingest", "--zenoh", "--host", "0.0.0.0",
              "--port", "8000"]
    # Not published: buses send clips over Zenoh; the REST API is for the stack's network.
    volumes:
      - dtccl-data:/var/lib/dtccl
      - ${DTCCL_PKI_DIR:-./deploy/pki}/ingest:/etc/dtccl/tls:ro
    depends_on:
      <<: *after-bootstrap
      zenoh: { condition: service_started }

  worker-cpu:
    <<: *cloud
    command: ["celery", "-A", "services.pipeline.worker", "worker", "-Q", "replay,augment",
              "--concurrency", "2", "-n", "cpu@%h", "-l", "INFO"]
    depends_on: *after-bootstrap
    deploy:
      replicas: 2

  trainer:
    <<: *cloud
    image: dtccl-trainer:latest
    build: { context: ., dockerfile: deploy/trainer.Dockerfile }
    # --pool=solo: CUDA does not survive a forked pool.
    command: ["celery", "-A", "services.pipeline.worker", "worker", "-Q", "train",
              "--pool=solo", "--concurrency", "1", "-n", "trainer@%h", "-l", "INFO"]
    depends_on: *after-bootstrap
    deploy:
      resources:
        reservations:
          devices:
            - driver: nvidia
              count: 1
              capabilities: [gpu]

  gate:
    <<: *cloud
    command: ["celery", "-A", "services.pipeline.worker", "worker", "-Q", "gate",
              "--pool=solo", "--concurrency", "1", "-n", "gate@%h", "-l", "INFO"]
    environment:
      <<: *cloud-env
      # Promotions are signed with this key (mounted read-only; see deploy/README.md).
      DTCCL_RELEASE_KEY: /run/secrets/release_key
      DTCCL_RELEASE_DIR: /var/lib/dtccl/releases
      # ... and announced to the buses over Zenoh, which fetch the artifact from this worker.
      DTCCL_RELEASE_ANNOUNCE: "true"
    volumes:
      - dtccl-data:/var/lib/dtccl
      - ${DTCCL_PKI_DIR:-./deploy/pki}/gate:/etc/dtccl/tls:ro
    secrets: [release_key]
    depends_on: *after-bootstrap

  dashboard:
    <<: *cloud
    # The gate's app: the dashboard page, model routes and the fleet's liveliness.
    command: ["python", "-m", "services.gate", "--host", "0.0.0.0", "--port", "8100"]
    volumes:
      - dtccl-data:/var/lib/dtccl
      - ${DTCCL_PKI_DIR:-./deploy/pki}/gate:/etc/dtccl/tls:ro
    ports: ["8100:8100"]
    depends_on: *after-bootstrap

  bus-01:
    <<: *bus
    environment: &bus-env
      DTCCL_BUS_ID: bus-01
      DTCCL_ROUTE: corridor-main
      DTCCL_MODEL_NAME: planner # the gate signs releases of this model (DTCCL_MODEL_NAME)
      DTCCL_VEHICLE_CLASS: ebus-12m
      DTCCL_SEED: "1"
      DTCCL_ZENOH_CONNECT: tls/zenoh:7447
      DTCCL_ZENOH_TLS_DIR: /etc/dtccl/tls
      DTCCL_SPOOL_DIR: /home/dtccl/spool
      DTCCL_MODELS_DIR: /home/dtccl/models
      DTCCL_TRUSTED_KEYS: /run/secrets/release_pub
    volumes: ["${DTCCL_PKI_DIR:-./deploy/pki}/bus-01:/etc/dtccl/tls:ro"]
    secrets: [release_pub]

  bus-02:
    <<: *bus
    environment:
      <<: *bus-env
      DTCCL_BUS_ID: bus-02
      DTCCL_SEED: "2"
    volumes: ["${DTCCL_PKI_DIR:-./deploy/pki}/bus-02:/etc/dtccl/tls:ro"]
    secrets: [release_pub]

  bus-03:
    <<: *bus
    environment:
      <<: *bus-env
      DTCCL_BUS_ID: bus-03
      DTCCL_SEED: "3"
    volumes: ["${DTCCL_PKI_DIR:-./deploy/pki}/bus-03:/etc/dtccl/tls:ro"]
    secrets: [release_pub]

secrets:
  release_key:
    file: ${DTCCL_RELEASE_KEY_FILE:?set DTCCL_RELEASE_KEY_FILE to the release private key (see deploy/README.md)}
  release_pub:
    file: ${DTCCL_RELEASE_PUB_FILE:?set DTCCL_RELEASE_PUB_FILE to the release public key}

volumes:
  dtccl-data:
  redis-data:
  db-data:
