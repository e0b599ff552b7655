"""The edge agent's settings: environment variables with the ``DTCCL_`` prefix.

Lists (``DTCCL_ZENOH_CONNECT``, ``DTCCL_TRUSTED_KEYS``, ``DTCCL_ROOT_KEYS``) are
comma-separated. No key is trusted by default: without ``DTCCL_TRUSTED_KEYS`` (and without a
root-signed release-key list, with ``DTCCL_ROOT_KEYS``) every announced release is refused as
``unknown_key`` (the bus keeps driving its installed model).
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

from pydantic import Field, field_validator, model_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

from dtccl.protocol.keys import KeyExprError, check_id
from dtccl.protocol.settings_util import split_csv

CommaList = Annotated[list[str], NoDecode]


class EdgeSettings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="DTCCL_", frozen=True, extra="ignore")

    bus_id: str = "bus-000"
    route: str = "corridor-main"
    vehicle_class: str = "ebus-12m"
    model_name: str = "planner"  # the pipeline's model name (services/pipeline/config.py)
    zenoh_connect: CommaList = Field(default_factory=lambda: ["tcp/127.0.0.1:7447"])
    # The folder of this party's TLS identity (dtccl fleet enroll): <name>.pem, <name>.key,
    # ca.pem; required with tls/ endpoints (docs/SECURITY.md)
    zenoh_tls_dir: Path | None = None
    spool_dir: Path = Path("var/edge/spool")
    spool_max_bytes: int = Field(default=512 << 20, ge=1)
    spool_policy: Literal["drop_oldest", "reject_new"] = "drop_oldest"
    models_dir: Path = Path("var/edge/models")
    base_policy: Path | None = None  # default: the shipped base policy
    trusted_keys: CommaList = Field(default_factory=list)  # *.pub files or folders of them
    # The pinned root keys (*.pub files or folders): with them the bus takes the newer
    # root-signed release-key lists announcements carry, which replace DTCCL_TRUSTED_KEYS
    # (then only the keys until the first list); without them lists are ignored.
    root_keys: CommaList = Field(default_factory=list)
    max_artifact_bytes: int = Field(default=256 << 20, ge=1)
    source: Literal["sim", "log"] = "sim"
    log_dir: Path | None = None  # source=log: a folder of recorded clip files
    km: float | None = Field(default=None, gt=0)  # stop after this many km (sim); None: run on
    seed: int = Field(default=0, ge=0)
    # sim: ``route`` drives the whole route (nominal scenes and the hotspots on it);
    # ``hotspots`` only the route's hotspot places in turn, skipping the km between (a demo
    # or a test that wants disengagements fast; km per event is then not the road's)
    scenes: Literal["route", "hotspots"] = "route"
    status_period_s: float = Field(default=5.0, gt=0)
    resend_initial_s: float = Field(default=1.0, gt=0)
    resend_max_s: float = Field(default=60.0, gt=0)
    max_in_flight: int = Field(default=16, ge=1)
    fetch_timeout_s: float = Field(default=30.0, gt=0)

    @field_validator("zenoh_connect", "trusted_keys", "root_keys", mode="before")
    @classmethod
    def _split(cls, v: object) -> object:
        return split_csv(v)  # comma-separated in the environment

    @field_validator("bus_id", "vehicle_class", "model_name")
    @classmethod
    def _id(cls, v: str) -> str:
        try:
            return check_id(v, "id")
        except KeyExprError as exc:
            raise ValueError(str(exc)) from None

    @model_validator(mode="after")
    def _consistent(self) -> EdgeSettings:
        if self.source == "log" and self.log_dir is None:
            raise ValueError("DTCCL_SOURCE=log needs DTCCL_LOG_DIR (a folder of clip files)")
        if not self.zenoh_connect:
            raise ValueError("DTCCL_ZENOH_CONNECT is empty: give at least one endpoint")
        if self.resend_max_s < self.resend_initial_s:
            raise ValueError("DTCCL_RESEND_MAX_S must be >= DTCCL_RESEND_INITIAL_S")
        return self


__all__ = ["EdgeSettings"]
