"""Where the installed eclipse-sumo wheel keeps its data: the networks we ship routes on
(``tools/game``), found without importing the wheel."""

from __future__ import annotations

import importlib.util
from pathlib import Path


def sumo_game_dir() -> Path:
    """``tools/game`` of the installed eclipse-sumo wheel (found without importing it)."""
    spec = importlib.util.find_spec("sumo")
    if spec is None or not spec.submodule_search_locations:
        raise FileNotFoundError("the eclipse-sumo wheel (package 'sumo') is not installed")
    return Path(next(iter(spec.submodule_search_locations))) / "tools" / "game"
