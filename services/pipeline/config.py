"""Pipeline settings (env prefix ``DTCCL_``): where the broker, results, database and objects
are, and the sizes of every stage. One class for the workers, the enqueue hook and the CLI.

Embedded default (nothing to install): a ``filesystem://`` broker in ``<data_dir>/broker`` and
``db+sqlite:///<data_dir>/celery-results.db`` results. The stack sets
``DTCCL_BROKER_URL=redis://redis:6379/0`` and ``DTCCL_RESULT_BACKEND=redis://redis:6379/1``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

from pydantic import Field, NonNegativeFloat, NonNegativeInt, PositiveInt, field_validator
from pydantic_settings import NoDecode

from dtccl.protocol.settings_util import split_csv
from services.ingest.config import IngestSettings

CommaList = Annotated[list[str], NoDecode]


class PipelineSettings(IngestSettings):
    """Plus ``DTCCL_DATA_DIR`` / ``DTCCL_DATABASE_URL`` / ``DTCCL_STORE_DIR`` (ingest's)."""

    # -- Celery ---------------------------------------------------------------------------------
    broker_url: str | None = None  # None: filesystem:// under data_dir
    result_backend: str | None = None  # None: db+sqlite:/// under data_dir
    queue_prefix: str = ""  # e.g. "test-1a2b-": isolates queues on a shared broker
    redis_key_prefix: str = ""  # kombu's global_keyprefix: every broker key starts with it
    # Redis redelivers a task whose worker died (no ack) only after this many seconds; it must
    # exceed the longest task (a training run), or a running task is handed out twice.
    visibility_timeout_s: PositiveInt = 4 * 3600
    broker_poll_s: float = Field(default=0.1, gt=0)  # filesystem broker polling
    max_retries: int = Field(default=5, ge=0)  # transient errors (database, broker, disk)
    retry_backoff_max_s: PositiveInt = 600
    # -- policies -------------------------------------------------------------------------------
    model_name: str = "planner"
    base_policy_dir: Path | None = None  # None: the shipped base policy
    # Extra ``policy_version`` strings that mean the base policy (clips recorded by buses
    # that named it differently); ``<dir>@<sha12>`` of its weights always matches.
    base_policy_versions: CommaList = Field(default_factory=list)
    torch_threads: int | None = Field(default=None, ge=1)
    # -- replay filter and augmentation ---------------------------------------------------------
    replay_runs: PositiveInt = 5
    seed: int = Field(default=0, ge=0)
    augment_stride: PositiveInt = 5
    negative_operators: CommaList | None = None  # None: every operator
    # -- training -------------------------------------------------------------------------------
    train_min_clips: PositiveInt = 8  # new kept, augmented clips that start a training run
    auto_train: bool = True
    method: str = "dtccl"
    finetune_steps: PositiveInt = 200
    finetune_batch_size: PositiveInt = 32
    # Caps the budget at this many passes over the round's triplets (None: no cap): 25 is
    # what 200 steps of 32 give the offline experiment's ~260 triplets; a round of a few
    # clips (~50 triplets) then takes ~40 steps instead of being drilled ~130 times over the
    # same anchors, which cost nominal points in measured runs (docs/RESULTS.md).
    finetune_max_epochs: float | None = Field(default=25.0, gt=0)
    finetune_min_triplets: PositiveInt = 4
    finetune_lr: float = Field(default=1e-4, gt=0)
    finetune_grad_clip: float = Field(default=5.0, gt=0)
    finetune_warmup_fraction: float = Field(default=0.05, ge=0, lt=1)
    replay_data_dirs: CommaList = Field(default_factory=list)  # the pretraining replay buffer
    replay_samples: PositiveInt = 256  # built once under data_dir when none is given
    # -- gate -----------------------------------------------------------------------------------
    holdout_modulus: int = Field(default=5, ge=2)  # sha256(clip id) mod m == 0: held out
    holdout_max_clips: PositiveInt = 64
    # Folders of held-out disengagement clip files (``*.mcap``, replay-filter-kept clips of
    # passes no training clip came from) the gate judges on besides the held-out share.
    holdout_clip_dirs: CommaList = Field(default_factory=list)
    nominal_count: PositiveInt = 8
    nominal_seed: int = Field(default=101, ge=0)
    routes: CommaList = Field(default_factory=list)  # empty: every route
    gate_min_gain: NonNegativeFloat = 0.01
    gate_max_nominal_drop: NonNegativeFloat = 0.01
    gate_collision_tolerance: NonNegativeFloat = 0.0
    auto_gate: bool = True
    # Split evaluations a gate worker keeps in memory (services/gate/eval_cache.py), so that an
    # unchanged champion is not driven through the same scenes again; 0: no cache.
    gate_cache_entries: NonNegativeInt = 32
    # -- publishing -----------------------------------------------------------------------------
    release_key: Path | None = None  # PEM ed25519 private key; None: promotions are not signed
    release_dir: Path | None = None  # signed releases go here (default <data_dir>/releases)
    vehicle_class: str = "ebus-12m"
    release_lifetime_days: PositiveInt = 90
    # True: also announce promotions to the fleet over Zenoh and serve the artifacts
    # (services.gate.publish.ZenohReleasePublisher; routers from DTCCL_ZENOH_CONNECT).
    release_announce: bool = False

    @field_validator(
        "base_policy_versions",
        "negative_operators",
        "replay_data_dirs",
        "routes",
        "holdout_clip_dirs",
        mode="before",
    )
    @classmethod
    def _split(cls, v: object) -> object:
        return split_csv(v)  # comma-separated in the environment

    @field_validator("finetune_max_epochs", mode="before")
    @classmethod
    def _no_cap(cls, v: object) -> object:
        # DTCCL_FINETUNE_MAX_EPOCHS=none (or empty): no cap, the whole finetune_steps budget
        return None if isinstance(v, str) and v.strip().lower() in ("", "none") else v

    # -- resolved paths -------------------------------------------------------------------------
    def resolved_broker_url(self) -> str:
        return self.broker_url or "filesystem://"

    def resolved_result_backend(self) -> str:
        if self.result_backend:
            return self.result_backend
        return f"db+sqlite:///{(self.data_dir / 'celery-results.db').resolve()}"

    def broker_dir(self) -> Path:
        return (self.data_dir / "broker").resolve()

    def work_dir(self) -> Path:
        return (self.data_dir / "work").resolve()

    def policy_cache_dir(self) -> Path:
        return (self.data_dir / "policies").resolve()

    def resolved_release_dir(self) -> Path:
        return self.release_dir or self.data_dir / "releases"

    def resolved_base_policy_dir(self) -> Path:
        if self.base_policy_dir is not None:
            return self.base_policy_dir
        from dtccl.planners.learned.planner import default_policy_path

        return default_policy_path()

    def queue(self, name: str) -> str:
        return f"{self.queue_prefix}{name}"
