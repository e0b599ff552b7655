"""Sizes of the tiny learning run that CI uses to prove the recipe (fixtures in conftest)."""

from dtccl.planners.learned.dataset import DatasetConfig
from services.trainer.pretrain import PretrainConfig

TINY = DatasetConfig(
    samples=96, hotspot_fraction=0.25, seed=3, frame_stride=10, scenarios_per_shard=2,
    routes=("corridor-main",), val_every=2,
)  # fmt: skip
TRAIN = PretrainConfig(epochs=2, batch_size=16, lr=2e-3, seed=5)
