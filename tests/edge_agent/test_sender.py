"""The forwarder on the in-memory link: send, ack, resend with backoff, outages, bad acks."""

from __future__ import annotations

from link_testing import sha

from dtccl.protocol.keys import ack_key
from dtccl.protocol.link import MemoryHub
from dtccl.protocol.messages import ClipAck, encode
from dtccl.protocol.receiver import ClipReceiver, MemoryClipStore
from edge_agent.sender import Backoff, Forwarder
from edge_agent.spool import Spool


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def _setup(tmp_path, n: int = 3, **kw):
    hub, clock = MemoryHub(), Clock()
    store = MemoryClipStore()
    receiver = ClipReceiver(hub.link(), store)
    spool = Spool(tmp_path, 1 << 20)
    for i in range(n):
        data = f"clip {i}".encode() * 10
        spool.put(f"bus-1-c{i}", data, sha(data))
    f = Forwarder(hub.link(), spool, "bus-1", backoff=Backoff(1.0, 4.0), clock=clock, **kw)
    return hub, clock, receiver, spool, f


def test_every_clip_is_sent_acked_and_deleted(tmp_path) -> None:
    _, _, receiver, spool, f = _setup(tmp_path)
    assert f.pump() == 3
    assert spool.depth == 0 and f.counters["acked"] == 3
    assert receiver.counters["stored"] == 3


def test_an_outage_is_bridged_by_resends_with_backoff(tmp_path) -> None:
    hub, clock, receiver, spool, f = _setup(tmp_path)
    hub.online = False
    assert f.pump() == 3 and spool.depth == 3  # sent into the void
    clock.t = 0.5
    assert f.pump() == 0  # not due yet
    clock.t = 1.3  # > 1 s (+20 % jitter at most)
    assert f.pump() == 3  # second attempt, still down
    clock.t = 2.5
    assert f.pump() == 0  # the backoff doubled: 2 s
    hub.online = True
    clock.t = 4.0
    assert f.pump() == 3 and spool.depth == 0
    assert f.counters["resent"] == 6 and receiver.counters["stored"] == 3


def test_in_flight_is_bounded(tmp_path) -> None:
    hub, clock, _, spool, f = _setup(tmp_path, n=5, max_in_flight=2)
    hub.online = False
    assert f.pump() == 2 and f.pump() == 0
    hub.online = True
    clock.t = 2.0
    assert f.pump() == 2 and f.pump() == 2 and f.pump() == 1 and spool.depth == 0


def test_acks_that_do_not_fit_are_counted_and_ignored(tmp_path) -> None:
    hub, _, _, spool, f = _setup(tmp_path, n=1)
    hub.online = False
    f.pump()
    hub.online = True
    link = hub.link()
    digest = spool.get("bus-1-c0").sha256
    link.put(ack_key("bus-1", "bus-1-c0"), b"{oops")
    wrong_bus = ClipAck(bus_id="bus-2", clip_id="bus-1-c0", status="stored", sha256=digest)
    link.put(ack_key("bus-1", "bus-1-c0"), encode(wrong_bus))
    assert f.counters["malformed"] == 2 and spool.depth == 1
    # a retry request makes the clip due at once; a final rejection drops it
    retry = ClipAck(
        bus_id="bus-1", clip_id="bus-1-c0", status="rejected", retry=True, sha256=digest
    )
    link.put(ack_key("bus-1", "bus-1-c0"), encode(retry))
    hub.online = False
    assert f.pump() == 1  # due now, although its backoff has not passed
    hub.online = True
    final = ClipAck(
        bus_id="bus-1", clip_id="bus-1-c0", status="rejected", reason="invalid", sha256=digest
    )
    link.put(ack_key("bus-1", "bus-1-c0"), encode(final))
    assert spool.depth == 0 and f.counters["rejected"] == 1 and f.counters["acked"] == 0


def test_an_ack_must_echo_the_sha256_sent_or_nothing_is_deleted(tmp_path, caplog) -> None:
    """Forged acks of every kind, without the clip's sha256 or with another one: the clip
    stays spooled, each is counted and logged, its resend schedule is untouched; the genuine
    ack (the receiver's, echoing the sha256) then deletes it."""
    hub, clock, receiver, spool, f = _setup(tmp_path, n=1)
    hub.online = False
    assert f.pump() == 1  # sent into the void: awaiting its ack
    hub.online = True
    link = hub.link()
    forged = [
        ClipAck(bus_id="bus-1", clip_id="bus-1-c0", status=status, sha256=digest, **kw)
        for status, kw in (("stored", {}), ("duplicate", {}), ("rejected", {"reason": "x"}),
                           ("rejected", {"retry": True}))
        for digest in (None, "0" * 64)
    ]  # fmt: skip
    with caplog.at_level("WARNING", logger="edge_agent.sender"):
        for ack in forged:
            link.put(ack_key("bus-1", "bus-1-c0"), encode(ack))
    assert spool.depth == 1 and f.counters["unverified_ack"] == len(forged) == 8
    assert (f.counters["acked"], f.counters["rejected"], f.counters["retry_requested"]) == (0,) * 3
    assert sum("keeping the clip" in r.message for r in caplog.records) == len(forged)
    assert f.pump() == 0  # a forged retry request did not make it due either
    clock.t = 1.3
    assert f.pump() == 1 and spool.depth == 0 and f.counters["acked"] == 1
    assert receiver.counters["stored"] == 1


def test_unacked_clips_are_resent_oldest_first_before_newer_ones(tmp_path) -> None:
    hub, clock, receiver, spool, f = _setup(tmp_path, n=6, max_in_flight=2)
    sent: list[str] = []
    hub.link().subscribe("dtccl/fleet/bus-1/clips/*", lambda s: sent.append(s.key.rsplit("/")[-1]))
    hub.online = False
    assert f.pump() == 2  # c0, c1 into the void
    clock.t = 1.3  # both due again: they go before c2
    hub.online = True
    assert f.pump() == 2 and f.pump() == 2 and f.pump() == 2 and spool.depth == 0
    assert sent == [f"bus-1-c{i}" for i in range(6)]  # what reached the cloud, in order
    assert f.counters["resent"] == 2 and receiver.counters["stored"] == 6


def test_the_pump_cost_bench_runs() -> None:
    import json
    import subprocess
    import sys
    from pathlib import Path

    script = Path(__file__).resolve().parents[2] / "bench" / "forwarder_pump.py"
    out = subprocess.run(
        [sys.executable, str(script), "--sizes", "3", "40", "--pumps", "5"],
        capture_output=True, text=True, timeout=60, check=True,
    )  # fmt: skip
    doc = json.loads(out.stdout)
    costs = doc["us_per_pump"]
    assert set(costs) == {"3", "40"} and all(v > 0 for v in costs.values())
