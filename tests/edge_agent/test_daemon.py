"""``python -m edge_agent`` as a process: env settings, a real policy, clips acked, bad
messages survived, a clean exit on SIGTERM; bad settings are one ``error:`` line."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from link_testing import wait_for

from dtccl.protocol.keys import ALL_STATUS, ack_key, announce_key, status_key
from dtccl.protocol.link import ZenohLink
from dtccl.protocol.messages import BusStatus, decode
from dtccl.protocol.receiver import ClipReceiver, FileClipStore
from dtccl.protocol.router import InProcessRouter

ROOT = Path(__file__).resolve().parents[2]


def _env(tmp_path: Path, **kw: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("DTCCL_")}
    env.update(OMP_NUM_THREADS="1", **{f"DTCCL_{k.upper()}": v for k, v in kw.items()})
    return env


@pytest.mark.timeout(120)
def test_the_daemon_forwards_survives_garbage_and_stops_on_sigterm(tmp_path, recorded) -> None:
    with InProcessRouter() as router:
        cloud = ZenohLink.connect([router.endpoint])
        assert cloud.wait_connected(20)
        receiver = ClipReceiver(cloud, FileClipStore(tmp_path / "cloud"))
        statuses: list[BusStatus] = []
        cloud.subscribe(ALL_STATUS, lambda s: statuses.append(decode(BusStatus, s.payload)))
        env = _env(
            tmp_path,
            bus_id="bus-001",
            zenoh_connect=router.endpoint,
            source="log",
            log_dir=str(recorded),
            spool_dir=str(tmp_path / "spool"),
            models_dir=str(tmp_path / "models"),
            status_period_s="0.3",
            resend_initial_s="0.3",
            resend_max_s="1",
        )
        proc = subprocess.Popen(
            [sys.executable, "-m", "edge_agent"],
            cwd=ROOT,
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        try:
            assert wait_for(lambda: receiver.counters["stored"] == 12, 90), receiver.counters
            # garbage on every key the bus listens to
            cloud.put(ack_key("bus-001", "bus-001-c00000"), b"\x00garbage")
            cloud.put(announce_key("ebus-12m"), b'{"protocol": 1}')
            cloud.put(status_key("bus-001"), b"not for the bus")
            assert wait_for(lambda: statuses and statuses[-1].malformed >= 2, 20)
            assert proc.poll() is None, "the daemon died on bad input"
            s = statuses[-1]
            assert (s.spool_depth, s.clips_acked, s.events) == (0, 12, 12)
            assert s.policy_version.startswith("base-policy@")
            proc.send_signal(signal.SIGTERM)
            _, err = proc.communicate(timeout=30)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.communicate()
        assert proc.returncode == 0, err
        assert "signal 15: stopping" in err
        cloud.close()


@pytest.mark.timeout(150)
def test_the_daemon_sends_over_mutual_tls_with_its_enrolled_identity(
    tmp_path, pki, secure_router
) -> None:
    """DTCCL_ZENOH_TLS_DIR: the bus shows its certificate (bus-07.pem) to a tls/ router with
    the generated ACL; its clips reach ingest (dtccl:ingest) and are acked."""
    from link_testing import write_clips

    from dtccl.protocol.receiver import MemoryClipStore

    log_dir = tmp_path / "log"
    write_clips(log_dir, "bus-07", 3)
    cloud = pki.link(secure_router, "ingest")
    receiver = ClipReceiver(cloud, MemoryClipStore())
    env = _env(
        tmp_path, bus_id="bus-07", zenoh_connect=secure_router.endpoint, source="log",
        log_dir=str(log_dir), spool_dir=str(tmp_path / "spool"),
        models_dir=str(tmp_path / "models"), resend_initial_s="0.3", resend_max_s="1",
        zenoh_tls_dir=str(pki.identity("bus-07").cert.parent),
    )  # fmt: skip
    proc = subprocess.Popen(
        [sys.executable, "-m", "edge_agent"], cwd=ROOT, env=env, stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert wait_for(lambda: receiver.counters["stored"] == 3, 120), receiver.counters
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, err
    receiver.close()
    cloud.close()


@pytest.mark.timeout(60)
@pytest.mark.parametrize(
    ("settings", "message"),
    [
        ({"source": "log"}, "DTCCL_SOURCE=log needs DTCCL_LOG_DIR"),
        ({"bus_id": "bus/1"}, "DTCCL_BUS_ID"),
        ({"spool_policy": "keep_all"}, "DTCCL_SPOOL_POLICY"),
        ({"trusted_keys": "/nonexistent.pub"}, "/nonexistent.pub: cannot read public key"),
        ({"zenoh_connect": "tls/127.0.0.1:9"}, "needs DTCCL_ZENOH_TLS_DIR"),
        ({"zenoh_connect": "tls/127.0.0.1:9", "zenoh_tls_dir": "/nonexistent"}, "is missing"),
    ],
)
def test_bad_settings_are_one_error_line(tmp_path, settings, message: str) -> None:
    env = _env(
        tmp_path,
        spool_dir=str(tmp_path / "s"),
        models_dir=str(tmp_path / "m"),
        **{"zenoh_connect": "tcp/127.0.0.1:9", **settings},
    )
    out = subprocess.run(
        [sys.executable, "-m", "edge_agent"], cwd=ROOT, env=env, capture_output=True, text=True,
        timeout=50,
    )  # fmt: skip
    assert out.returncode == 2, out.stderr
    last = out.stderr.strip().splitlines()[-1]
    assert last.startswith("error: ") and message in last
