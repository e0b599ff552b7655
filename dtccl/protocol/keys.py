"""Every Zenoh key expression of the fleet link, built and parsed here and nowhere else.

::

    dtccl/fleet/{bus_id}/clips/{clip_id}     put      bus -> cloud  MCAP, ClipHeader attachment
    dtccl/fleet/{bus_id}/acks/{clip_id}      put      cloud -> bus  ClipAck
    dtccl/fleet/{bus_id}/status              put      bus -> cloud  BusStatus (periodic)
    dtccl/fleet/{bus_id}/updates             put      bus -> cloud  UpdateReport
    dtccl/fleet/{bus_id}/alive               liveliness token of a running bus
    dtccl/models/{vehicle_class}/announce    put      cloud -> bus  ModelAnnouncement
    dtccl/models/{vehicle_class}/latest      queryable            the latest ModelAnnouncement
    dtccl/models/{vehicle_class}/{model}/{version}/artifact/{i}   queryable   piece i of the
                                             packed model (``Manifest.chunk_bytes`` each)

Ids are single key chunks: letters, digits, ``.``, ``_``, ``-`` (no ``/`` and none of Zenoh's
wildcard or reserved characters), so an id can never widen a subscription.
"""

from __future__ import annotations

from dtccl.errors import DtcclError
from dtccl.ids import id_problem

FLEET = "dtccl/fleet"
MODELS = "dtccl/models"


class KeyExprError(DtcclError, ValueError):
    """A key expression or an id in it is malformed."""


def check_id(value: str, what: str) -> str:
    """``value`` if it is a valid id chunk, else ``KeyExprError`` naming ``what`` and the value."""
    problem = id_problem(value, what)
    if problem is not None:
        raise KeyExprError(problem)
    return value


def clip_key(bus_id: str, clip_id: str) -> str:
    return f"{FLEET}/{check_id(bus_id, 'bus id')}/clips/{check_id(clip_id, 'clip id')}"


def ack_key(bus_id: str, clip_id: str) -> str:
    return f"{FLEET}/{check_id(bus_id, 'bus id')}/acks/{check_id(clip_id, 'clip id')}"


def status_key(bus_id: str) -> str:
    return f"{FLEET}/{check_id(bus_id, 'bus id')}/status"


def updates_key(bus_id: str) -> str:
    return f"{FLEET}/{check_id(bus_id, 'bus id')}/updates"


def alive_key(bus_id: str) -> str:
    return f"{FLEET}/{check_id(bus_id, 'bus id')}/alive"


def acks_of(bus_id: str) -> str:
    """What a bus subscribes to for its acks."""
    return f"{FLEET}/{check_id(bus_id, 'bus id')}/acks/*"


ALL_CLIPS = f"{FLEET}/*/clips/*"
ALL_STATUS = f"{FLEET}/*/status"
ALL_UPDATES = f"{FLEET}/*/updates"
ALL_ALIVE = f"{FLEET}/*/alive"


def announce_key(vehicle_class: str) -> str:
    return f"{MODELS}/{check_id(vehicle_class, 'vehicle class')}/announce"


def latest_key(vehicle_class: str) -> str:
    return f"{MODELS}/{check_id(vehicle_class, 'vehicle class')}/latest"


def artifact_key(vehicle_class: str, model: str, version: str, index: int) -> str:
    """Piece ``index`` of a release's artifact. A bus derives it from the signed manifest's
    class, model and version, never from what an announcement says."""
    if not isinstance(index, int) or isinstance(index, bool) or index < 0:
        raise KeyExprError(f"artifact chunk index must be an integer >= 0, got {index!r}")
    return (
        f"{MODELS}/{check_id(vehicle_class, 'vehicle class')}/{check_id(model, 'model')}/"
        f"{check_id(version, 'version')}/artifact/{index}"
    )


def parse_artifact_key(key: str) -> tuple[str, str, str, int]:
    """``(vehicle_class, model, version, index)`` of an ``artifact_key``; ``KeyExprError``
    if ``key`` is not one."""
    parts = key.split("/")
    if len(parts) != 7 or "/".join(parts[:2]) != MODELS or parts[5] != "artifact":
        raise KeyExprError(f"{key!r} is not {MODELS}/CLASS/MODEL/VERSION/artifact/INDEX")
    c, m, v, i = parts[2], parts[3], parts[4], parts[6]
    if not i.isdigit() or (len(i) > 1 and i.startswith("0")) or len(i) > 9:
        raise KeyExprError(f"{key!r}: chunk index {i!r} is not a decimal number")
    return check_id(c, "vehicle class"), check_id(m, "model"), check_id(v, "version"), int(i)


def artifacts_of(vehicle_class: str) -> str:
    """What a model publisher serves for one vehicle class (every piece of every release)."""
    return f"{MODELS}/{check_id(vehicle_class, 'vehicle class')}/*/*/artifact/*"


def parse_fleet_key(key: str, kind: str) -> tuple[str, str]:
    """``(bus_id, item_id)`` of ``dtccl/fleet/{bus_id}/{kind}/{item_id}``; ``KeyExprError`` if
    ``key`` has another shape or invalid ids."""
    parts = key.split("/")
    if len(parts) != 5 or "/".join(parts[:2]) != FLEET or parts[3] != kind:
        raise KeyExprError(f"key {key!r} is not {FLEET}/{{bus_id}}/{kind}/{{id}}")
    return check_id(parts[2], "bus id"), check_id(parts[4], f"{kind} id")


def parse_bus_key(key: str, kind: str) -> str:
    """``bus_id`` of ``dtccl/fleet/{bus_id}/{kind}`` (status, updates, alive)."""
    parts = key.split("/")
    if len(parts) != 4 or "/".join(parts[:2]) != FLEET or parts[3] != kind:
        raise KeyExprError(f"key {key!r} is not {FLEET}/{{bus_id}}/{kind}")
    return check_id(parts[2], "bus id")


def key_matches(pattern: str, key: str) -> bool:
    """Zenoh's matching for the wildcards used here: ``*`` one chunk, ``**`` any chunks
    (the in-memory link uses it; the real link leaves it to Zenoh)."""

    def match(p: list[str], k: list[str]) -> bool:
        if not p:
            return not k
        if p[0] == "**":
            return any(match(p[1:], k[i:]) for i in range(len(k) + 1))
        if not k:
            return False
        return (p[0] == "*" or p[0] == k[0]) and match(p[1:], k[1:])

    return match(pattern.split("/"), key.split("/"))
