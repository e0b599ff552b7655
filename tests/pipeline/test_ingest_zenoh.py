"""``python -m services.pipeline ingest --zenoh`` as a real process: a bus puts a real clip
over real Zenoh (an in-process router on loopback), ingest stores it, acks it and its
enqueue hook sends ``replay_filter(clip_id)`` to the broker."""

from __future__ import annotations

import hashlib
import json
import signal
import socket
import subprocess
import sys
import threading
import time
from base64 import b64decode

import pytest
from pipeline_setup import REPO, make_pipeline

# pytest-timeout counts fixture setup: the first test of a worker builds the session's tiny
# policy and its corridor clips (1-3 min on the loaded 2-core machine), and a timed-out
# session fixture fails every pipeline test after it. The waits below have their own bounds.
pytestmark = pytest.mark.timeout(600)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _queued(settings) -> list[tuple[str, list]]:
    out = []
    for f in sorted((settings.broker_dir() / "queue").iterdir()):
        msg = json.loads(f.read_text())
        out.append((msg["headers"]["task"], json.loads(b64decode(msg["body"]))[0]))
    return out


def test_a_clip_over_zenoh_reaches_the_replay_queue(
    tiny_policy, tiny_dataset, clip_files, tmp_path
):
    from dtccl.clips.reader import read_clip
    from dtccl.protocol.keys import acks_of, clip_key
    from dtccl.protocol.link import ZenohLink
    from dtccl.protocol.messages import CLIP_ENCODING, ClipAck, ClipHeader, decode, encode
    from dtccl.protocol.router import InProcessRouter
    from services.pipeline.celery_app import TASK_REPLAY

    p = make_pipeline(tmp_path / "data", tiny_policy, tiny_dataset[0])
    path = clip_files[0]
    meta = read_clip(path).metadata
    p.ctx.registry.register_bus(meta.bus_id)
    data = path.read_bytes()
    acks: list[ClipAck] = []
    with InProcessRouter() as router:
        env = p.env(zenoh_connect=router.endpoint, migrate_on_start=False)
        log = open(tmp_path / "ingest.log", "wb")  # noqa: SIM115 (closed below)
        proc = subprocess.Popen(
            [sys.executable, "-m", "services.pipeline", "ingest", "--zenoh",
             "--port", str(_free_port())],
            cwd=REPO, env=env, stdout=log, stderr=subprocess.STDOUT,
        )  # fmt: skip
        bus = ZenohLink.connect([router.endpoint])
        try:
            assert bus.wait_connected(20)
            got = threading.Event()

            def on_ack(sample) -> None:
                acks.append(decode(ClipAck, sample.payload))
                got.set()

            bus.subscribe(acks_of(meta.bus_id), on_ack)
            sha = hashlib.sha256(data).hexdigest()
            header = ClipHeader(
                bus_id=meta.bus_id, clip_id=meta.clip_id, sha256=sha, length=len(data)
            )
            deadline = time.monotonic() + 60
            while not got.is_set() and time.monotonic() < deadline:  # resend, as a bus does
                assert proc.poll() is None, (tmp_path / "ingest.log").read_text()
                bus.put(clip_key(meta.bus_id, meta.clip_id), data, attachment=encode(header),
                        encoding=CLIP_ENCODING, block=True)  # fmt: skip
                got.wait(1.0)
        finally:
            bus.close()
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
            log.close()
    assert acks, (tmp_path / "ingest.log").read_text()
    assert acks[0].status in ("stored", "duplicate") and acks[0].clip_id == meta.clip_id
    clip = p.ctx.registry.get_clip(meta.clip_id)
    assert clip.enqueued_at is not None
    assert (TASK_REPLAY, [meta.clip_id]) in _queued(p.settings)
