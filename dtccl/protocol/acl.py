"""The router's access control, generated from the fleet roster (the one generator).

``access_control(roster)`` is Zenoh 1.x's ``access_control`` block (default **deny**) keyed on
the TLS certificate's common name (``identity.py``). It drives the compose router
(``deploy/zenoh/router.json5``, written by ``dtccl fleet router-config``), the embedded
demo's in-process router and the tests' routers (``router.InProcessRouter(tls=...)``).

What each identity may do (``flows``: ingress = from that peer into the router, egress = from
the router to it; Zenoh checks that the rule's key expression *includes* the message's):

================  =====================================================================
a bus ``B``       put ``fleet/B/clips/*``, ``fleet/B/status``, ``fleet/B/updates``; declare
(class ``C``)     the token ``fleet/B/alive``; subscribe to ``fleet/B/acks/*`` and
                  ``models/C/announce``; query ``models/C/latest`` and
                  ``models/C/*/*/artifact/*``; receive those puts and replies; learn of the
                  cloud's clip / status / update subscriptions and of ``models/C``'s
                  queryables (without them its session would have no route for its puts)
``dtccl:ingest``  subscribe to every bus's clips, statuses and updates; put acks; ask and
                  watch the buses' liveliness tokens
``dtccl:gate``    put announcements, serve and answer ``models/**``; and, for its dashboard,
                  subscribe to statuses and updates and ask the liveliness tokens
anybody else      nothing (and without a certificate of the fleet CA no TLS link at all)
================  =====================================================================

So a bus cannot put as another bus, put acks or announcements, read another bus's clips or
acks, serve a queryable, reply to a query, or fetch another class's models; nobody but ingest
receives clips. A put with no allowing rule is dropped silently by the router (the sender
sees no error), so the protocol never relies on errors: the bus counts acks.

Messages from the router's own session (the embedded demo's cloud side runs on it) pass no
transport and are not filtered: that session is the router itself.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from typing import Any

from dtccl.protocol.identity import Identity, cloud_name
from dtccl.protocol.keys import (
    ALL_ALIVE,
    ALL_CLIPS,
    ALL_STATUS,
    ALL_UPDATES,
    FLEET,
    MODELS,
    acks_of,
    alive_key,
    announce_key,
    artifacts_of,
    check_id,
    latest_key,
    status_key,
    updates_key,
)

ALL_ACKS = f"{FLEET}/*/acks/*"
ALL_ANNOUNCE = f"{MODELS}/*/announce"
ALL_MODELS = f"{MODELS}/**"


def _clips_of(bus_id: str) -> str:
    return f"{FLEET}/{check_id(bus_id, 'bus id')}/clips/*"


def _rule(rid: str, flow: str, messages: Sequence[str], keys: Sequence[str]) -> dict[str, Any]:
    return {
        "id": rid,
        "permission": "allow",
        "flows": [flow],
        "messages": list(messages),
        "key_exprs": list(keys),
    }


def _bus_rules(bus_id: str, vehicle_class: str) -> list[dict[str, Any]]:
    b, c = check_id(bus_id, "bus id"), check_id(vehicle_class, "vehicle class")
    models = [latest_key(c), artifacts_of(c)]
    p = f"bus:{b}"
    return [
        _rule(f"{p}:put", "ingress", ["put"], [_clips_of(b), status_key(b), updates_key(b)]),
        _rule(f"{p}:token", "ingress", ["liveliness_token"], [alive_key(b)]),
        _rule(f"{p}:subscribe", "ingress", ["declare_subscriber"], [acks_of(b), announce_key(c)]),
        _rule(f"{p}:receive", "egress", ["put"], [acks_of(b), announce_key(c)]),
        _rule(f"{p}:query", "ingress", ["query"], models),
        _rule(f"{p}:replies", "egress", ["reply"], models),
        # Declarations the bus must see to have a route: the cloud's subscriptions to what
        # it puts (the keys only, no data) and its class's queryables.
        _rule(
            f"{p}:routes",
            "egress",
            ["declare_subscriber"],
            [ALL_CLIPS, ALL_STATUS, ALL_UPDATES],
        ),
        _rule(f"{p}:queryables", "egress", ["declare_queryable"], [f"{MODELS}/{c}/**"]),
    ]


def _watch_rules(p: str) -> list[dict[str, Any]]:
    """Reading the fleet's statuses, update reports and liveliness (ingest and gate)."""
    return [
        _rule(f"{p}:watch", "ingress", ["declare_subscriber"], [ALL_STATUS, ALL_UPDATES]),
        _rule(f"{p}:watched", "egress", ["put"], [ALL_STATUS, ALL_UPDATES]),
        _rule(
            f"{p}:alive",
            "ingress",
            ["liveliness_query", "declare_liveliness_subscriber"],
            [ALL_ALIVE],
        ),
        _rule(f"{p}:tokens", "egress", ["liveliness_token"], [ALL_ALIVE]),
    ]


def _ingest_rules() -> list[dict[str, Any]]:
    p = cloud_name("ingest")
    return [
        _rule(f"{p}:clips", "ingress", ["declare_subscriber"], [ALL_CLIPS]),
        _rule(f"{p}:receive", "egress", ["put"], [ALL_CLIPS]),
        _rule(f"{p}:ack", "ingress", ["put"], [ALL_ACKS]),
        _rule(f"{p}:routes", "egress", ["declare_subscriber"], [ALL_ACKS]),
        *_watch_rules(p),
    ]


def _gate_rules() -> list[dict[str, Any]]:
    p = cloud_name("gate")
    return [
        _rule(f"{p}:announce", "ingress", ["put"], [ALL_ANNOUNCE]),
        _rule(f"{p}:routes", "egress", ["declare_subscriber"], [ALL_ANNOUNCE]),
        _rule(f"{p}:serve", "ingress", ["declare_queryable", "reply"], [ALL_MODELS]),
        _rule(f"{p}:queries", "egress", ["query"], [ALL_MODELS]),
        *_watch_rules(p),
    ]


def access_control(roster: Mapping[str, str]) -> dict[str, Any]:
    """Zenoh's ``access_control`` block for the buses of ``roster`` (bus id -> vehicle
    class) and the cloud identities; default deny. Deterministic (sorted by bus id)."""
    rules: list[dict[str, Any]] = []
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []

    def add(name: str, its_rules: list[dict[str, Any]]) -> None:
        rules.extend(its_rules)
        subjects.append({"id": name, "cert_common_names": [name]})
        policies.append({"id": name, "rules": [r["id"] for r in its_rules], "subjects": [name]})

    add(cloud_name("ingest"), _ingest_rules())
    add(cloud_name("gate"), _gate_rules())
    for bus_id, vehicle_class in sorted(roster.items()):
        add(bus_id, _bus_rules(bus_id, vehicle_class))
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def _path(p: os.PathLike[str] | str) -> str:
    return os.fspath(p)


def tls_listen(identity: Identity) -> dict[str, Any]:
    """``transport.link.tls`` of a router: its certificate, the fleet CA, mutual TLS."""
    return {
        "root_ca_certificate": _path(identity.ca),
        "listen_certificate": _path(identity.cert),
        "listen_private_key": _path(identity.key),
        "enable_mtls": True,
        "close_link_on_expiration": True,
    }


def tls_connect(identity: Identity) -> dict[str, Any]:
    """``transport.link.tls`` of a client: its certificate, the fleet CA to check the router.
    (``enable_mtls`` on a client is what makes Zenoh present the certificate at all.)"""
    return {
        "enable_mtls": True,
        "root_ca_certificate": _path(identity.ca),
        "connect_certificate": _path(identity.cert),
        "connect_private_key": _path(identity.key),
        "verify_name_on_connect": True,
    }


def secure_router_config(
    listen: Sequence[str], identity: Identity, roster: Mapping[str, str]
) -> dict[str, Any]:
    """A router that listens only on ``tls/`` endpoints, with mTLS and the access control."""
    for e in listen:
        if not e.startswith("tls/"):
            raise ValueError(f"a secure router listens on tls/ endpoints only, not {e!r}")
    return {
        "mode": "router",
        "listen": {"endpoints": list(listen)},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {"link": {"protocols": ["tls"], "tls": tls_listen(identity)}},
        "access_control": access_control(roster),
    }


__all__ = [
    "access_control",
    "secure_router_config",
    "tls_connect",
    "tls_listen",
]
