"""The pipeline's queues and task names: what ingest sends, the app routes and the tasks register,
in a module of their own so that none of those imports another for a name."""

from __future__ import annotations

REPLAY, AUGMENT, TRAIN, GATE = "replay", "augment", "train", "gate"
QUEUES = (REPLAY, AUGMENT, TRAIN, GATE)

# Task names are part of the wire format (ingest sends them by name): keep them stable.
TASK_REPLAY = "dtccl.pipeline.replay_filter"
TASK_AUGMENT = "dtccl.pipeline.augment"
TASK_TRAIN = "dtccl.pipeline.train"
TASK_GATE = "dtccl.pipeline.gate"
TASK_QUEUE = {TASK_REPLAY: REPLAY, TASK_AUGMENT: AUGMENT, TASK_TRAIN: TRAIN, TASK_GATE: GATE}
