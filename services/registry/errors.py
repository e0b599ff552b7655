"""Registry errors. Each says what was wrong in words an API can pass on as its ``detail``."""

from __future__ import annotations

from dtccl.errors import DtcclError


class RegistryError(DtcclError):
    """Base class."""


class NotFoundError(RegistryError, LookupError):
    """No such bus, clip, version, alias, ..."""


class ConflictError(RegistryError):
    """The operation contradicts what is stored (e.g. a clip id reused for other bytes)."""


class AuthError(RegistryError):
    """A bus token that does not match, or a disabled bus."""

    def __init__(self, message: str, *, forbidden: bool = False) -> None:
        super().__init__(message)
        self.forbidden = forbidden  # True: the bus is known but may not send (403, not 401)


class SchemaMissingError(RegistryError):
    """The database answers but holds no registry tables (never migrated)."""
