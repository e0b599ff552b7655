"""Fleet identities: a fleet CA and the X.509 certificates Zenoh's mutual TLS checks.

Every party on the link holds a certificate signed by the fleet CA; the router accepts only
TLS links whose peer shows one (``enable_mtls``), and its access control (``acl.py``) picks
the rules by the certificate's common name:

==================  ===================  ===============================================
who                 common name          files (``OUT/``)
==================  ===================  ===============================================
a bus               its bus id           ``<bus id>.pem``, ``<bus id>.key``, ``ca.pem``
ingest              ``dtccl:ingest``     ``ingest.pem``, ``ingest.key``, ``ca.pem``
the gate            ``dtccl:gate``       ``gate.pem``, ``gate.key``, ``ca.pem``
the router          ``dtccl:router``     ``router.pem``, ``router.key``, ``ca.pem``
==================  ===================  ===============================================

A bus id can never be a cloud name: ids have no ``:`` (``keys.check_id``). The CA folder
holds ``ca.pem``, ``ca.key`` (0600, never leaves the operator's machine) and the roster
``fleet.json`` (bus id -> vehicle class), from which the router's access control is
generated: enrolling a bus means a new roster entry, a regenerated router config and a router
restart (Zenoh's ACL is read once, at start).

Keys are ECDSA P-256 (what rustls, Zenoh's TLS, verifies everywhere); certificates carry the
key usages and extended key usages webpki requires (clientAuth for parties, serverAuth and
the router's host names / IPs as subjectAltNames for the router).
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import json
import os
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from dtccl.atomic import atomic_file
from dtccl.errors import DtcclError
from dtccl.protocol.keys import check_id

CA_CERT, CA_KEY, ROSTER = "ca.pem", "ca.key", "fleet.json"
CLOUD_ROLES = ("ingest", "gate")
ROUTER = "router"
DEFAULT_ROUTER_HOSTS = ("localhost", "127.0.0.1", "zenoh")


class IdentityError(DtcclError, ValueError):
    """A CA folder, roster or identity that cannot be used (names what is wrong)."""


def cloud_name(role: str) -> str:
    """The common name of a cloud service (``dtccl:ingest``, ``dtccl:gate``, ``dtccl:router``)."""
    if role not in (*CLOUD_ROLES, ROUTER):
        raise IdentityError(f"cloud role {role!r}: use one of {', '.join(CLOUD_ROLES)}")
    return f"dtccl:{role}"


@dataclass(frozen=True)
class Identity:
    """The three files a Zenoh TLS endpoint needs: its certificate, its key, the CA."""

    name: str  # the certificate's common name
    cert: Path
    key: Path
    ca: Path

    @classmethod
    def load(cls, folder: str | os.PathLike[str], stem: str) -> Identity:
        """``folder/<stem>.pem`` + ``.key`` + ``ca.pem``; ``IdentityError`` if one is missing."""
        d = Path(folder)
        cert, key, ca = d / f"{stem}.pem", d / f"{stem}.key", d / CA_CERT
        for p in (cert, key, ca):
            if not p.is_file():
                raise IdentityError(f"identity {stem!r}: {p} is missing (run dtccl fleet enroll)")
        return cls(common_name(cert), cert, key, ca)


def link_identity(
    endpoints: Iterable[str], tls_dir: str | os.PathLike[str] | None, stem: str
) -> Identity | None:
    """The identity a daemon connects with (``DTCCL_ZENOH_TLS_DIR`` / ``<stem>.pem``), or None
    for plain ``tcp/`` endpoints without one (a local development router). ``tls/``
    endpoints without a folder are refused: a client would show no certificate."""
    tls = [e for e in endpoints if e.startswith("tls/")]
    if tls_dir is None:
        if tls:
            raise IdentityError(
                f"{tls[0]} needs DTCCL_ZENOH_TLS_DIR: a folder with {stem}.pem, {stem}.key "
                "and ca.pem (dtccl fleet enroll)"
            )
        return None
    return Identity.load(tls_dir, stem)


def common_name(cert_path: str | os.PathLike[str]) -> str:
    cert = x509.load_pem_x509_certificate(Path(cert_path).read_bytes())
    names = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)
    if not names:
        raise IdentityError(f"{cert_path}: the certificate has no common name")
    return str(names[0].value)


def _pem_key(key: ec.EllipticCurvePrivateKey) -> bytes:
    return key.private_bytes(
        serialization.Encoding.PEM,
        serialization.PrivateFormat.PKCS8,
        serialization.NoEncryption(),
    )


def _write(path: Path, data: bytes, *, private: bool) -> None:
    # Private keys 0600 (atomic_file's default); certificates and rosters 0644.
    with atomic_file(path, permissions=None if private else 0o644) as f:
        f.write(data)


def _key_usage(*, ca: bool) -> x509.KeyUsage:
    """A CA signs certificates (and revocation lists); a party signs its TLS handshakes."""
    return x509.KeyUsage(
        digital_signature=not ca,
        content_commitment=False,
        key_encipherment=False,
        data_encipherment=False,
        key_agreement=False,
        key_cert_sign=ca,
        crl_sign=ca,
        encipher_only=False,
        decipher_only=False,
    )


def _now() -> dt.datetime:
    return dt.datetime.now(dt.UTC).replace(microsecond=0)


def create_ca(folder: str | os.PathLike[str], *, days: int = 3650, name: str = "dtccl fleet CA"):
    """A new fleet CA in ``folder`` (``ca.pem``, ``ca.key``, an empty roster). Refuses to
    overwrite an existing CA: every identity it signed would stop being trusted."""
    d = Path(folder)
    if (d / CA_KEY).exists() or (d / CA_CERT).exists():
        raise IdentityError(f"{d} already holds a CA; refusing to overwrite it")
    d.mkdir(parents=True, exist_ok=True)
    key = ec.generate_private_key(ec.SECP256R1())
    subject = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, name)])
    now = _now()
    cert = (
        x509.CertificateBuilder()
        .subject_name(subject)
        .issuer_name(subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - dt.timedelta(minutes=5))
        .not_valid_after(now + dt.timedelta(days=days))
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(_key_usage(ca=True), critical=True)
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), False)
        .sign(key, hashes.SHA256())
    )
    _write(d / CA_KEY, _pem_key(key), private=True)
    _write(d / CA_CERT, cert.public_bytes(serialization.Encoding.PEM), private=False)
    write_roster(d, {})
    return d / CA_CERT


def _load_ca(ca_dir: Path) -> tuple[x509.Certificate, ec.EllipticCurvePrivateKey]:
    try:
        cert = x509.load_pem_x509_certificate((ca_dir / CA_CERT).read_bytes())
        key = serialization.load_pem_private_key((ca_dir / CA_KEY).read_bytes(), None)
    except FileNotFoundError as exc:
        raise IdentityError(f"{ca_dir} is not a fleet CA ({exc.filename} is missing)") from None
    except ValueError as exc:
        raise IdentityError(f"{ca_dir}: unreadable CA files ({exc})") from None
    if not isinstance(key, ec.EllipticCurvePrivateKey):
        raise IdentityError(f"{ca_dir / CA_KEY}: not an EC key")
    return cert, key


def issue(
    ca_dir: str | os.PathLike[str],
    out_dir: str | os.PathLike[str],
    common: str,
    stem: str,
    *,
    server_hosts: Iterable[str] = (),
    days: int = 365,
) -> Identity:
    """A key and a certificate for ``common`` signed by the CA in ``ca_dir``, written as
    ``out_dir/<stem>.pem`` / ``.key`` beside a copy of ``ca.pem``. With ``server_hosts`` it is
    a listener's (serverAuth, those names and IPs as subjectAltNames), else a client's."""
    ca = Path(ca_dir)
    ca_cert, ca_key = _load_ca(ca)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    key = ec.generate_private_key(ec.SECP256R1())
    now = _now()
    hosts = list(server_hosts)
    builder = (
        x509.CertificateBuilder()
        .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, common)]))
        .issuer_name(ca_cert.subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - dt.timedelta(minutes=5))
        .not_valid_after(min(now + dt.timedelta(days=days), ca_cert.not_valid_after_utc))
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(_key_usage(ca=False), critical=True)
        .add_extension(
            x509.ExtendedKeyUsage(
                [ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]
                if hosts
                else [ExtendedKeyUsageOID.CLIENT_AUTH]
            ),
            critical=False,
        )
        .add_extension(
            x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), False
        )
    )
    if hosts:
        names: list[x509.GeneralName] = []
        for h in hosts:
            try:
                names.append(x509.IPAddress(ipaddress.ip_address(h)))
            except ValueError:
                names.append(x509.DNSName(h))
        builder = builder.add_extension(x509.SubjectAlternativeName(names), critical=False)
    cert = builder.sign(ca_key, hashes.SHA256())
    _write(out / f"{stem}.key", _pem_key(key), private=True)
    _write(out / f"{stem}.pem", cert.public_bytes(serialization.Encoding.PEM), private=False)
    if (out / CA_CERT).resolve() != (ca / CA_CERT).resolve():
        _write(out / CA_CERT, (ca / CA_CERT).read_bytes(), private=False)
    return Identity(common, out / f"{stem}.pem", out / f"{stem}.key", out / CA_CERT)


def read_roster(ca_dir: str | os.PathLike[str]) -> dict[str, str]:
    """The enrolled buses: bus id -> vehicle class (``fleet.json`` in the CA folder)."""
    path = Path(ca_dir) / ROSTER
    try:
        doc = json.loads(path.read_text())
        buses = doc["buses"]
        roster = {check_id(b, "bus id"): check_id(c, "vehicle class") for b, c in buses.items()}
    except FileNotFoundError:
        raise IdentityError(f"{path} is missing (create the CA with dtccl fleet ca)") from None
    except (ValueError, KeyError, TypeError, AttributeError) as exc:
        raise IdentityError(f"{path}: not a fleet roster ({exc})") from None
    return dict(sorted(roster.items()))


def write_roster(ca_dir: str | os.PathLike[str], roster: Mapping[str, str]) -> None:
    doc = {"format": "dtccl.fleet-roster/1", "buses": dict(sorted(roster.items()))}
    _write(Path(ca_dir) / ROSTER, (json.dumps(doc, indent=2) + "\n").encode(), private=False)


def enroll_bus(
    ca_dir: str | os.PathLike[str],
    out_dir: str | os.PathLike[str],
    bus_id: str,
    *,
    vehicle_class: str,
    days: int = 365,
) -> Identity:
    """A bus's identity (CN = its id) and its roster entry (re-enrolling renews the cert)."""
    check_id(bus_id, "bus id")
    check_id(vehicle_class, "vehicle class")
    roster = read_roster(ca_dir)
    identity = issue(ca_dir, out_dir, bus_id, bus_id, days=days)
    roster[bus_id] = vehicle_class
    write_roster(ca_dir, roster)
    return identity


def enroll_cloud(
    ca_dir: str | os.PathLike[str],
    out_dir: str | os.PathLike[str],
    role: str,
    *,
    hosts: Iterable[str] = DEFAULT_ROUTER_HOSTS,
    days: int = 365,
) -> Identity:
    """A cloud identity: ``ingest``, ``gate`` (clients) or ``router`` (the listener, with
    ``hosts`` as the names buses connect to)."""
    name = cloud_name(role)
    server = tuple(hosts) if role == ROUTER else ()
    if role == ROUTER and not server:
        raise IdentityError("the router's certificate needs at least one host name or IP")
    return issue(ca_dir, out_dir, name, role, server_hosts=server, days=days)


__all__ = [
    "CLOUD_ROLES",
    "DEFAULT_ROUTER_HOSTS",
    "ROUTER",
    "Identity",
    "IdentityError",
    "cloud_name",
    "common_name",
    "create_ca",
    "enroll_bus",
    "enroll_cloud",
    "issue",
    "link_identity",
    "read_roster",
    "write_roster",
]
