"""Sizes of the tiny learning run that CI uses to prove the recipe (fixtures in conftest)."""

import pytest
import torch

from dtccl.imitation.dataset import DatasetConfig
from services.trainer.pretrain import PretrainConfig

TINY = DatasetConfig(
    samples=96, hotspot_fraction=0.25, seed=3, frame_stride=10, scenarios_per_shard=2,
    routes=("corridor-main",), val_every=2,
)  # fmt: skip
# One torch thread in the config itself, not only in the fixture below: a wider-scoped
# fixture's run (e.g. ``tiny_run``) starts before that fixture, under whatever thread
# count the process has then, and a float sum's order depends on it.
TRAIN = PretrainConfig(epochs=2, batch_size=16, lr=2e-3, seed=5, threads=1)


@pytest.fixture(autouse=True)
def one_torch_thread():
    """Torch on one thread inside the test (2 shared cores: no oversubscription)."""
    prev = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(prev)
