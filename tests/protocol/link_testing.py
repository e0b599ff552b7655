"""Helpers for the fleet-link tests (tests/protocol and tests/edge_agent): real clip files,
release keys and signed releases, waiting with a deadline."""

from __future__ import annotations

import hashlib
import importlib.util
import time
from dataclasses import replace
from datetime import UTC, datetime, timedelta
from functools import lru_cache
from pathlib import Path
from typing import ClassVar

from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

from dtccl.protocol.artifact import pack_checkpoint
from dtccl.protocol.manifest import (
    Manifest,
    SignedManifest,
    chunk_count,
    digest_artifact,
    key_id,
    sign_manifest,
)

TESTS = Path(__file__).resolve().parent.parent
BASE_POLICY = TESTS.parent / "dtccl" / "planners" / "learned" / "data" / "base-policy"
VEHICLE_CLASS = "ebus-12m"
MODEL = "base-policy"


@lru_cache(maxsize=1)
def base_record():
    """The clip tests' record (tests/clips/conftest.py: a cut-in on the corridor, driven the
    way a bus does), built once per process."""
    spec = importlib.util.spec_from_file_location(
        "_clips_conftest", TESTS / "clips" / "conftest.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    from dtccl.generation.generator import GeneratorConfig, generate_scenarios, split_specs

    config = GeneratorConfig(horizon_steps=module.CLIP_FRAMES - 1 - 20)
    specs = split_specs("cut_in", 1, seed=3, routes=["corridor-main"], config=config)
    (scenario,) = generate_scenarios(specs, config=config)
    return module.make_record(scenario)


def write_clips(folder: Path, bus_id: str, n: int, start: int = 0) -> list[Path]:
    """``n`` valid clip files of ``bus_id`` (ids ``<bus>-c00000``, ...) in ``folder``."""
    from dtccl.clips.writer import write_clip

    r = base_record()
    paths = []
    for i in range(start, start + n):
        clip_id = f"{bus_id}-c{i:05d}"
        rec = replace(r, metadata=replace(r.metadata, clip_id=clip_id, bus_id=bus_id))
        paths.append(write_clip(rec, Path(folder) / f"{clip_id}.mcap"))
    return paths


def sha(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


@lru_cache(maxsize=4)
def signing_key(seed: int) -> Ed25519PrivateKey:
    return Ed25519PrivateKey.from_private_bytes(hashlib.sha256(f"key-{seed}".encode()).digest())


def public_pem(seed: int) -> bytes:
    from cryptography.hazmat.primitives import serialization

    return (
        signing_key(seed)
        .public_key()
        .public_bytes(serialization.Encoding.PEM, serialization.PublicFormat.SubjectPublicKeyInfo)
    )


def trusted(*seeds: int) -> dict:
    return {key_id(signing_key(s).public_key()): signing_key(s).public_key() for s in seeds}


ROOT = 100  # the seed of the tests' root key (dtccl.protocol.keyring)


def key_list(version: int, *seeds: int, root: int = ROOT, issued: datetime | None = None):
    """The release keys ``seeds`` as list ``version``, signed by root key ``root``."""
    from dtccl.protocol.keyring import sign_key_list

    public = [signing_key(s).public_key() for s in seeds]
    now = issued or datetime.now(UTC)
    return sign_key_list(public, signing_key(root), version=version, now=now)


@lru_cache(maxsize=1)
def base_artifact() -> bytes:
    return pack_checkpoint(BASE_POLICY)


def make_release(
    version: str,
    counter: int,
    *,
    artifact: bytes | None = None,
    key: int = 0,
    model: str = MODEL,
    vehicle_class: str = VEHICLE_CLASS,
    created: datetime | None = None,
    lifetime: timedelta = timedelta(days=1),
    length: int | None = None,
) -> tuple[SignedManifest, bytes]:
    data = base_artifact() if artifact is None else artifact
    created = created or datetime.now(UTC) - timedelta(minutes=1)
    m = Manifest(
        model=model,
        version=version,
        **_digest(data, length),
        created=created,
        expires=created + lifetime,
        release_counter=counter,
        vehicle_class=vehicle_class,
    )
    return sign_manifest(m, signing_key(key)), data


def _digest(data: bytes, length: int | None) -> dict:
    """The manifest's fields for ``data``; with ``length``, a manifest that claims that many
    bytes (as many piece digests as it needs; they cannot all match)."""
    fields = digest_artifact([data]).fields()
    if length is not None:
        n = chunk_count(length, fields["chunk_bytes"])
        fields |= {"length": length, "chunks": (fields["chunks"][0],) * n}
    return fields


def wait_for(predicate, timeout_s: float = 20.0, step_s: float = 0.02) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(step_s)
    return bool(predicate())


class FleetPKI:
    """A fleet CA in ``folder`` with the router, ingest and gate identities and enrolled
    buses (``BUSES``: bus id -> vehicle class); ``stranger`` is a bus-shaped identity from
    another CA. ``identity(name)`` gives one; ``router(**kw)`` an unstarted TLS + ACL
    ``InProcessRouter`` on the roster (the generator the compose router uses too)."""

    BUSES: ClassVar[dict[str, str]] = {
        "bus-07": VEHICLE_CLASS,
        "bus-08": VEHICLE_CLASS,
        "bus-09": "ebus-18m",
    }

    def __init__(self, folder: Path) -> None:
        from dtccl.protocol import identity as ident

        self.ca = folder / "ca"
        ident.create_ca(self.ca)
        self.ids = {
            role: ident.enroll_cloud(self.ca, folder / role, role)
            for role in ("router", "ingest", "gate")
        }
        for bus, vehicle_class in self.BUSES.items():
            self.ids[bus] = ident.enroll_bus(
                self.ca, folder / bus, bus, vehicle_class=vehicle_class
            )
        ident.create_ca(folder / "other-ca")
        self.ids["stranger"] = ident.enroll_bus(
            folder / "other-ca", folder / "stranger", "bus-07", vehicle_class=VEHICLE_CLASS
        )
        self.roster = ident.read_roster(self.ca)

    def identity(self, name: str):
        return self.ids[name]

    def router(self, **kw):
        from dtccl.protocol.router import InProcessRouter

        return InProcessRouter(tls=self.ids["router"], roster=self.roster, **kw)

    def link(self, router, name: str, *, timeout_s: float = 20.0):
        """A connected client link of ``name`` (AssertionError if it does not connect)."""
        from dtccl.protocol.link import ZenohLink

        link = ZenohLink.connect([router.endpoint], tls=self.ids[name])
        assert link.wait_connected(timeout_s), f"{name} did not connect"
        return link
