"""Buses: registration, per-bus tokens, authentication and the fleet view."""

from __future__ import annotations

from datetime import datetime

from sqlalchemy import select
from sqlalchemy.exc import IntegrityError

from services.registry._common import (
    RegistryBase,
    absent,
    bus_entry,
    check_text,
    get_bus_row,
    valid_bus_id,
)
from services.registry.errors import AuthError, ConflictError
from services.registry.models import (
    Bus,
    utcnow,
)
from services.registry.records import (
    BusEntry,
)
from services.registry.tokens import hash_token, new_token, token_matches


class BusOps(RegistryBase):
    """Buses and their tokens."""

    def register_bus(self, bus_id: str, *, description: str = "") -> tuple[BusEntry, str]:
        """Add a bus; returns it and its token (shown once: only its hash is stored)."""
        if not valid_bus_id(bus_id):
            raise ValueError(
                f"bus id {bus_id!r}: use letters, digits, '.', '_', '-' (max 128, no '/')"
            )
        check_text(description=description)
        token = new_token()
        try:
            with self._tx() as s:
                if s.get(Bus, bus_id) is not None:
                    raise ConflictError(f"bus {bus_id!r} is registered already")
                row = Bus(id=bus_id, token_sha256=hash_token(token), description=description)
                s.add(row)
                s.flush()
                entry = bus_entry(row)
        except IntegrityError:
            raise ConflictError(f"bus {bus_id!r} is registered already") from None
        return entry, token

    def rotate_bus_token(self, bus_id: str) -> str:
        """A new token for ``bus_id``; the old one stops working at once."""
        token = new_token()
        with self._tx() as s:
            row = get_bus_row(s, bus_id)
            row.token_sha256 = hash_token(token)
        return token

    def set_bus_disabled(self, bus_id: str, disabled: bool) -> BusEntry:
        with self._tx() as s:
            row = get_bus_row(s, bus_id)
            row.disabled = disabled
            return bus_entry(row)

    def authenticate_bus(self, bus_id: str, token: str) -> BusEntry:
        """The bus whose token this is; ``AuthError`` otherwise (``forbidden`` if disabled)."""
        if absent(bus_id):
            raise AuthError(f"unknown bus {bus_id!r}")
        with self._tx() as s:
            row = s.get(Bus, bus_id)
            if row is None:
                raise AuthError(f"unknown bus {bus_id!r}")
            if not token_matches(token, row.token_sha256):
                raise AuthError(f"bad token for bus {bus_id!r}")
            if row.disabled:
                raise AuthError(f"bus {bus_id!r} is disabled", forbidden=True)
            return bus_entry(row)

    def get_bus(self, bus_id: str) -> BusEntry:
        with self._tx() as s:
            return bus_entry(get_bus_row(s, bus_id))

    def record_bus_report(
        self, bus_id: str, *, running_version: str, at: datetime | None = None
    ) -> BusEntry:
        """What a bus said it runs (its heartbeat / model announcement ack)."""
        check_text(running_version=running_version)
        with self._tx() as s:
            row = get_bus_row(s, bus_id)
            row.running_version = running_version
            row.last_seen_at = at or utcnow()
            return bus_entry(row)

    def list_buses(self) -> tuple[BusEntry, ...]:
        """The fleet view, by bus id."""
        with self._tx() as s:
            return tuple(bus_entry(b) for b in s.scalars(select(Bus).order_by(Bus.id)))
