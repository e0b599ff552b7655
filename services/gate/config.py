"""The gate web app's settings: the registry's (``DTCCL_DATABASE_URL``, ...) plus the
fleet link."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

from pydantic import Field, field_validator
from pydantic_settings import NoDecode

from dtccl.protocol.settings_util import split_csv
from services.registry.config import RegistrySettings

CommaList = Annotated[list[str], NoDecode]


class GateAppSettings(RegistrySettings):
    """Plus ``DTCCL_ZENOH_CONNECT`` (empty here: no fleet link unless given) and
    ``DTCCL_FLEET_ALIVE_TIMEOUT_S`` (how long ``/fleet`` waits for liveliness replies)."""

    zenoh_connect: CommaList = Field(default_factory=list)
    # The folder of this party's TLS identity (dtccl fleet enroll): <name>.pem, <name>.key,
    # ca.pem; required with tls/ endpoints (docs/SECURITY.md)
    zenoh_tls_dir: Path | None = None
    fleet_alive_timeout_s: float = Field(default=0.5, gt=0, le=10)

    @field_validator("zenoh_connect", mode="before")
    @classmethod
    def _split(cls, v: object) -> object:
        return split_csv(v)  # comma-separated in the environment
