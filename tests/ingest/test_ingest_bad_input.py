"""Refused clips: every answer is a 4xx with a clear detail, and nothing is left behind (no
row, no object, no staging file, nothing enqueued)."""

from __future__ import annotations

import pytest


def _nothing_left(api):
    assert api.client.get("/clips").json()["total"] == 0
    assert [p for p in api.store.root.rglob("*") if p.is_file()] == []  # no object, no tmp
    assert api.recorder.clip_ids == []


def test_auth(api, clip_bytes):
    body = clip_bytes(0)
    cases = [
        ({"token": ""}, 401, "missing bearer token (Authorization: Bearer <bus token>)"),
        ({"token": "nope"}, 401, "bad token for bus 'bus-07'"),
        ({"bus": "bus-99"}, 401, "unknown bus 'bus-99'"),
        ({"token": api.other_token}, 401, "bad token for bus 'bus-07'"),
    ]
    for kwargs, code, detail in cases:
        r = api.post(body, **kwargs)
        assert (r.status_code, r.json()) == (code, {"detail": detail}), kwargs
    r = api.client.post("/clips", content=body, headers={"X-Bus-Id": "bus-07"})
    assert r.status_code == 401
    r = api.client.post("/clips", content=body, headers={"Authorization": f"Bearer {api.token}"})
    assert r.status_code == 422  # no X-Bus-Id
    api.registry.set_bus_disabled("bus-07", True)
    r = api.post(body)
    assert (r.status_code, r.json()) == (403, {"detail": "bus 'bus-07' is disabled"})
    _nothing_left(api)


def test_wrong_bus(api, clip_bytes):
    r = api.post(clip_bytes(0), bus="bus-08", token=api.other_token)
    assert r.status_code == 403
    assert r.json()["detail"].endswith("is from bus 'bus-07', sent as bus 'bus-08'")
    _nothing_left(api)


def test_same_clip_id_other_bytes_is_a_conflict(api, clip_bytes):
    first = api.post(clip_bytes(0))
    assert first.status_code == 201
    other = clip_bytes(0, software_version="9.9.9")  # same clip id, other bytes
    r = api.post(other)
    assert r.status_code == 409
    assert "is stored already with other content" in r.json()["detail"]
    assert api.client.get("/clips").json()["total"] == 1
    files = [p for p in (api.store.root / "objects").rglob("*") if p.is_file()]
    assert [p.name for p in files] == [first.json()["clip"]["sha256"]]
    # another bus resending a stored clip's bytes is refused too
    r = api.post(clip_bytes(0), bus="bus-08", token=api.other_token)
    assert (r.status_code, r.json()["detail"]) == (403, "this clip was sent by bus 'bus-07'")


def test_metadata_that_does_not_fit_the_registry(api, clip_bytes):
    r = api.post(clip_bytes(0, route="r" * 300))
    assert (r.status_code, r.json()["detail"]) == (
        422,
        "invalid clip: metadata route has 300 characters, at most 200",
    )
    _nothing_left(api)


def _truncated(body: bytes) -> bytes:
    return body[: len(body) // 2]


def _wrong_schema(body: bytes, tmp_path) -> bytes:
    from clips.clip_files import rewrite

    src = tmp_path / "src.mcap"
    src.write_bytes(body)

    def rename(name: str, enc: str) -> tuple[str, str]:
        return ("dtccl.clip.Frames" if name == "dtccl.clip.Frame" else name), enc

    return rewrite(src, tmp_path / "dst.mcap", schema=rename).read_bytes()


def _other_version(body: bytes, tmp_path) -> bytes:
    from clips.clip_files import rewrite

    src = tmp_path / "src.mcap"
    src.write_bytes(body)
    return rewrite(
        src, tmp_path / "v2.mcap", metadata=lambda m: {**m, "format_version": "dtccl.clip/2"}
    ).read_bytes()


@pytest.mark.parametrize(
    "make, detail",
    [
        (lambda b, t: b"", "invalid clip (not_mcap): empty body"),
        (lambda b, t: b'{"format": "json"}', "invalid clip (not_mcap): not an MCAP file"),
        (lambda b, t: _truncated(b), "invalid clip (truncated): truncated after frame"),
        (lambda b, t: b[:1000] + bytes([b[1000] ^ 0xFF]) + b[1001:], "invalid clip ("),
        (_wrong_schema, "invalid clip (schema): channel /dtccl/frame has schema"),
        (_other_version, "invalid clip (version): clip format version 'dtccl.clip/2'"),
    ],
    ids=["empty", "not_mcap", "truncated", "bitflip", "schema", "version"],
)
def test_corrupt_and_wrong_schema_clips(sqlite_api, clip_bytes, tmp_path, make, detail):
    r = sqlite_api.post(make(clip_bytes(0), tmp_path))
    assert r.status_code == 422, r.text
    assert r.json()["detail"].startswith(detail), r.json()
    assert "stage-" not in r.json()["detail"]  # never names our staging file
    _nothing_left(sqlite_api)


def test_oversized(small_api, clip_bytes):
    body = clip_bytes(0)  # ~0.5 MB, the cap is 100 kB
    r = small_api.post(body)
    assert (r.status_code, r.json()["detail"]) == (
        413,
        f"clip of {len(body)} bytes over the limit of 100000 bytes",
    )
    # without a Content-Length (chunked upload) the cap holds while reading
    headers = {"X-Bus-Id": "bus-07", "Authorization": f"Bearer {small_api.token}"}
    chunks = (body[i : i + 65536] for i in range(0, len(body), 65536))
    r = small_api.client.post("/clips", content=chunks, headers=headers)
    assert (r.status_code, r.json()["detail"]) == (
        413,
        "clip over the limit of 100000 bytes (max_clip_bytes)",
    )
    _nothing_left(small_api)


def test_enqueue_failure_keeps_the_clip_and_retries_on_resend(sqlite_api, clip_bytes):
    calls = []

    def flaky(clip):
        calls.append(clip.id)
        if len(calls) == 1:
            raise ConnectionError("broker down")

    sqlite_api.app.state.services.enqueue = flaky
    r = sqlite_api.post(clip_bytes(0))
    assert r.status_code == 201 and r.json()["clip"]["enqueued_at"] is None
    assert [c.id for c in sqlite_api.registry.clips_to_enqueue()] == [r.json()["clip"]["id"]]
    again = sqlite_api.post(clip_bytes(0))
    assert again.status_code == 200 and again.json()["clip"]["enqueued_at"] is not None
    assert len(calls) == 2 and sqlite_api.registry.clips_to_enqueue() == ()


def test_nul_in_paths_and_queries_is_not_a_server_error(api):
    c = api.client
    for url in ("/clips/a%00b", "/models/a%00/versions/1", "/models/x/aliases/%00"):
        assert c.get(url).status_code == 404, url
    for url in ("/clips?bus_id=a%00b", "/clips?route=%00", "/promotions?model_name=%00"):
        r = c.get(url)
        assert (r.status_code, r.json()["total"]) == (200, 0), url
    r = c.post("/clips", content=b"x", headers={"X-Bus-Id": "a\x00b", "Authorization": "Bearer x"})
    assert r.status_code == 401
