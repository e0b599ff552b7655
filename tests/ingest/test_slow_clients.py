"""Slow clients on a real uvicorn server (127.0.0.1): a request head that trickles in (or
never comes) and a body that stalls are cut off; normal and kept-alive requests are served
(issue 18: 1,000 slow-header sockets were never timed out)."""

from __future__ import annotations

import socket
import threading
import time

import pytest
from ingest_setup import make_api
from registry_setup import database_url

HEAD_S = 0.5


@pytest.fixture
def server(tmp_path):
    import uvicorn

    from dtccl.protocol.router import free_port
    from services.http_server import server_options

    api = make_api(database_url("sqlite", None, tmp_path), tmp_path)
    api.app.state.services.settings.body_timeout_s = HEAD_S
    port = free_port()
    config = uvicorn.Config(
        api.app, host="127.0.0.1", port=port, log_level="warning", **server_options(HEAD_S)
    )
    srv = uvicorn.Server(config)
    thread = threading.Thread(target=srv.run, daemon=True)
    thread.start()
    end = time.monotonic() + 20
    while not srv.started and time.monotonic() < end:
        time.sleep(0.02)
    assert srv.started
    yield api, port
    srv.should_exit = True
    thread.join(10)
    api.client.close()
    api.registry.dispose()


def _closed_within(sock: socket.socket, seconds: float) -> bool:
    """True if the server closes ``sock`` (recv gives b"" or a reset) within ``seconds``."""
    sock.settimeout(seconds)
    try:
        while sock.recv(4096):
            pass
    except TimeoutError:
        return False
    except ConnectionResetError:
        pass
    return True


def test_a_trickled_or_missing_request_head_is_cut_off(server):
    _, port = server
    silent = socket.create_connection(("127.0.0.1", port))
    slow = socket.create_connection(("127.0.0.1", port))
    slow.sendall(b"POST /clips HTTP/1.1\r\nHost: x\r\n")
    sent = 0
    try:
        for _ in range(30):  # a byte now and then: each used to cancel uvicorn's only timer
            time.sleep(HEAD_S / 5)
            slow.sendall(b"X")
            sent += 1
    except (BrokenPipeError, ConnectionResetError):
        pass  # closed on us while trickling: what should happen
    assert sent < 30 or _closed_within(slow, 10 * HEAD_S)
    assert _closed_within(silent, 10 * HEAD_S)
    slow.close()
    silent.close()


def test_normal_and_kept_alive_requests_are_served(server):
    import httpx

    _, port = server
    with httpx.Client(base_url=f"http://127.0.0.1:{port}") as client:
        for _ in range(3):  # one connection, a pause shorter than the deadline between
            assert client.get("/healthz").status_code == 200
            time.sleep(HEAD_S / 3)


def test_a_stalled_body_gets_408_and_leaves_nothing(server):
    api, port = server
    sock = socket.create_connection(("127.0.0.1", port))
    head = (
        "POST /clips HTTP/1.1\r\nHost: x\r\nX-Bus-Id: bus-07\r\n"
        f"Authorization: Bearer {api.token}\r\nContent-Type: application/octet-stream\r\n"
        "Content-Length: 100000\r\n\r\n"
    )
    sock.sendall(head.encode() + b"\x89MCAP0\r\n")
    sock.settimeout(10 * HEAD_S)
    # Read until the server closes: the head and the body can come in separate segments.
    reply = b""
    try:
        while chunk := sock.recv(4096):
            reply += chunk
    except (ConnectionResetError, TimeoutError):
        pass
    sock.close()
    assert reply.startswith(b"HTTP/1.1 408"), reply[:200]
    assert b"did not arrive within" in reply
    assert api.registry.list_clips().total == 0
    assert [p for p in api.store.root.rglob("*") if p.is_file()] == []
