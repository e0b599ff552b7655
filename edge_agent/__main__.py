"""``python -m edge_agent`` / ``dtccl-edge``: run one bus from ``DTCCL_*`` settings.

Exits 0 on SIGTERM / SIGINT after the scene in progress (the spool keeps what was not acked),
2 on bad settings (one ``error:`` line).
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import NoReturn


def build(settings):
    """The agent for ``settings`` on a real Zenoh client session."""
    from dtccl.protocol.identity import link_identity
    from dtccl.protocol.link import BUS_MAX_MESSAGE_BYTES, ZenohLink
    from edge_agent.agent import EdgeAgent, next_boot
    from edge_agent.policy import load_checked_policy
    from edge_agent.source import LogSource, SimSource

    if settings.source == "log":
        source = LogSource(settings.log_dir, settings.bus_id)
    else:
        source = SimSource(
            settings.bus_id,
            settings.route,
            seed=settings.seed,
            boot=next_boot(Path(settings.spool_dir)),
            hotspots_only=settings.scenes == "hotspots",
        )
    tls = link_identity(settings.zenoh_connect, settings.zenoh_tls_dir, settings.bus_id)
    # A bus takes no message larger than an artifact piece: a huge reply costs it nothing.
    link = ZenohLink.connect(
        settings.zenoh_connect, tls=tls, max_message_bytes=BUS_MAX_MESSAGE_BYTES
    )
    try:
        return EdgeAgent(settings, link, source, lambda p: load_checked_policy(p, settings.route))
    except BaseException:
        link.close()
        raise


def configure_logging(verbose: bool) -> None:
    """INFO for everything; with ``verbose`` the agent's own loggers (``edge_agent.*``) at
    DEBUG, never the libraries' (numba's DEBUG alone printed ~156k lines in 70 s)."""
    logging.basicConfig(
        level=logging.INFO,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
    )
    logging.getLogger("edge_agent").setLevel(logging.DEBUG if verbose else logging.INFO)
    logging.getLogger("numba").setLevel(logging.WARNING)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="dtccl-edge",
        description="The bus daemon; configured by DTCCL_* environment variables "
        "(docs/EDGE_AGENT.md).",
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="the agent's debug lines")
    args = parser.parse_args(argv)
    configure_logging(args.verbose)
    from pydantic import ValidationError

    from dtccl.protocol.manifest import KeyFileError
    from edge_agent.settings import EdgeSettings

    try:
        settings = EdgeSettings()
        agent = build(settings)
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first["loc"]) or "settings"
        print(f"error: DTCCL_{where.upper()}: {first['msg']}", file=sys.stderr)
        return 2
    except (KeyFileError, OSError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2

    def on_signal(signum, _frame) -> None:
        logging.getLogger("edge_agent").info("signal %d: stopping", signum)
        agent.stop.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    logging.getLogger("edge_agent").info(
        "bus %s up: %s, spool %s", settings.bus_id, agent.version, settings.spool_dir
    )
    agent.run()
    return 0


def run() -> NoReturn:
    """``dtccl-edge`` and ``python -m edge_agent``: ``main``, then out without the interpreter's
    finalization (the links are closed by then; ``dtccl.protocol.link.exit_after_close``)."""
    from dtccl.protocol.link import exit_after_close

    exit_after_close(main())


if __name__ == "__main__":
    run()
