"""``dtccl-edge -v``: the agent's own debug lines, not the libraries' (numba's DEBUG flood)."""

from __future__ import annotations

import logging

import pytest


@pytest.fixture
def clean_logging():
    root = logging.getLogger()
    saved = (root.handlers[:], root.level)
    names = ("edge_agent", "numba", "edge_agent.sender")
    levels = {n: logging.getLogger(n).level for n in names}
    root.handlers = []
    yield
    root.handlers, root.level = saved[0], saved[1]
    for n, level in levels.items():
        logging.getLogger(n).setLevel(level)


@pytest.mark.parametrize("verbose", [True, False])
def test_verbose_shows_the_agent_and_silences_numba(clean_logging, verbose) -> None:
    from edge_agent.__main__ import configure_logging

    configure_logging(verbose)
    assert logging.getLogger("edge_agent.sender").isEnabledFor(logging.DEBUG) is verbose
    assert logging.getLogger("edge_agent.sender").isEnabledFor(logging.INFO)
    assert not logging.getLogger("numba.core.ssa").isEnabledFor(logging.DEBUG)
    assert not logging.getLogger("numba").isEnabledFor(logging.INFO)
    assert not logging.getLogger("zenoh").isEnabledFor(logging.DEBUG)
