"""The bus daemon: drives (or replays) a bus, spools and forwards its clips over Zenoh, reports
its status and installs signed model releases. See docs/EDGE_AGENT.md."""
