# The sizes of the CI round (deploy/local/compose_round.py), on top of docker-compose.yml and
# deploy/compose.local.yml: every stage runs for real, small enough for two cores. The same
# settings as the embedded demo's test size (services/demo/config.py small()).
x-round-env: &round-env
  DTCCL_TRAIN_MIN_CLIPS: "2"
  DTCCL_REPLAY_RUNS: "1"
  DTCCL_FINETUNE_STEPS: "2"
  DTCCL_FINETUNE_BATCH_SIZE: "8"
  DTCCL_FINETUNE_MIN_TRIPLETS: "1"
  DTCCL_REPLAY_SAMPLES: "16"
  DTCCL_REPLAY_DATA_DIRS: /var/lib/dtccl/replay-buffer # made by the round's prep step
  DTCCL_NOMINAL_COUNT: "1"
  # Two fine-tuning steps cannot earn a point: the round's gate asks for no gain (its other
  # checks stand), so that the round goes on to sign, announce and swap.
  DTCCL_GATE_MIN_GAIN: "0.0"
  # The held-out set is the prepared one; every fleet clip trains.
  DTCCL_HOLDOUT_MODULUS: "1000"
  DTCCL_HOLDOUT_CLIP_DIRS: /var/lib/dtccl/heldout
  DTCCL_TORCH_THREADS: "1"
  # The round SIGKILLs a worker mid-task: its task must come back within the round. Above the
  # longest task here (the gate's evaluation, ~70 s on two busy cores): a shorter timeout
  # hands a running task to a second worker (harmless, tasks are idempotent, but wasted).
  DTCCL_VISIBILITY_TIMEOUT_S: "150"

x-bus-env: &bus-env
  DTCCL_SCENES: hotspots # only the route's hotspot places: disengagements within minutes
  DTCCL_STATUS_PERIOD_S: "2"

services:
  migrate: { environment: *round-env }
  bootstrap: { environment: *round-env }
  ingest: { environment: *round-env }
  worker-cpu:
    environment: *round-env
    command: ["celery", "-A", "services.pipeline.worker", "worker", "-Q", "replay,augment",
              "--concurrency", "1", "-n", "cpu@%h", "-l", "INFO"]
    deploy: { replicas: 1 }
  trainer: { environment: *round-env }
  gate: { environment: *round-env }
  dashboard: { environment: *round-env }
  bus-01: { environment: *bus-env }
  bus-02: { environment: *bus-env }
  bus-03: { environment: *bus-env }
