"""Settings helpers shared by every process that reads Zenoh endpoints from the environment."""

from __future__ import annotations


def split_csv(value: object) -> object:
    """``"tcp/a:7447, tcp/b:7447"`` -> ``["tcp/a:7447", "tcp/b:7447"]`` (a list of endpoints
    in one environment variable); anything that is not a string passes through for pydantic
    to validate."""
    if isinstance(value, str):
        return [s.strip() for s in value.split(",") if s.strip()]
    return value


__all__ = ["split_csv"]
