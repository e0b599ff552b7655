"""``python -m dtccl_cli``: the ``dtccl`` command."""

from dtccl_cli.entry import run

run()
