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
    assert (r.status_code, r.json()["detail"]) == (403, "this clip was sent by another bus")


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


# ---- issue 18: bounded cost, safe ids --------------------------------------------------------


@pytest.mark.parametrize("declared", [None, 1 << 20], ids=["honest-header", "lying-header"])
def test_a_decompression_bomb_is_refused_and_leaves_nothing(sqlite_api, declared):
    from services.ingest.bombs import zstd_bomb

    r = sqlite_api.post(zstd_bomb(declared=declared))  # 13 kB that inflate to 400 MiB
    assert r.status_code == 413, r.text
    assert "decompression budget" in r.json()["detail"]
    assert "stage-" not in r.json()["detail"]
    _nothing_left(sqlite_api)


@pytest.mark.parametrize("bad", ["bus-07-\U0001f68c", "../../etc/passwd", "a/b", ".x"])
def test_a_clip_id_outside_the_id_rule_is_a_422_before_anything_is_written(
    api, clip_bytes, tmp_path, bad
):
    """The emoji id got a 500 after its row and object were committed and it was enqueued
    (the Location header cannot hold it); traversal ids were stored, then unreachable."""
    from clips.clip_files import with_clip_id

    src = tmp_path / "src.mcap"
    src.write_bytes(clip_bytes(0))
    body = with_clip_id(src, tmp_path / "bad.mcap", bad).read_bytes()
    for _ in range(2):  # a resend gets the same answer
        r = api.post(body)
        assert r.status_code == 422, r.text
        assert "clip_id" in r.json()["detail"] and "not a valid id" in r.json()["detail"]
    _nothing_left(api)


def test_a_full_intake_answers_503_with_retry_after_before_reading(tmp_path, clip_bytes):
    from ingest_setup import make_api
    from registry_setup import database_url

    from services.ingest.limits import IntakeLimiter

    api = make_api(database_url("sqlite", None, tmp_path), tmp_path)
    limiter = api.app.state.services.limiter = IntakeLimiter(1)
    try:
        with limiter.slot():  # another clip in validation holds the one slot
            r = api.post(clip_bytes(0))
            assert r.status_code == 503, r.text
            assert r.headers["Retry-After"] == "5"
            assert "intake slots are busy" in r.json()["detail"]
            _nothing_left(api)
        assert limiter.busy == 1
        r = api.post(clip_bytes(0))  # the slot is free again
        assert r.status_code == 201
        assert r.headers["Location"] == f"/clips/{r.json()['clip']['id']}"
    finally:
        api.client.close()
        api.registry.dispose()


def test_the_bridge_waits_for_an_intake_slot_then_gives_up_without_an_ack(tmp_path, clip_bytes):
    """The Zenoh path shares the cap: a worker waits for a slot; past its wait it raises (the
    receiver sends no ack, the bus resends after its backoff) and nothing is written."""
    import hashlib

    from registry_setup import database_url

    from dtccl.clips.reader import read_clip
    from services.ingest.bridge import IntakeStore
    from services.ingest.intake import EnqueueRecorder
    from services.ingest.limits import IntakeBusy, IntakeLimiter
    from services.registry import Registry
    from services.registry.migrate import upgrade_database
    from services.store import FilesystemObjectStore

    url = database_url("sqlite", None, tmp_path)
    upgrade_database(url)
    registry = Registry(url)
    registry.register_bus("bus-07")
    limiter = IntakeLimiter(1)
    store = FilesystemObjectStore(tmp_path / "store")
    intake = IntakeStore(
        registry,
        store,
        max_bytes=4 << 20,
        enqueue=EnqueueRecorder(),
        limiter=limiter,
        slot_wait_s=0.2,
    )
    body = clip_bytes(0)
    src = tmp_path / "c.mcap"
    src.write_bytes(body)
    clip_id = read_clip(src).metadata.clip_id
    sha = hashlib.sha256(body).hexdigest()
    try:
        with limiter.slot(), pytest.raises(IntakeBusy):
            intake.store("bus-07", clip_id, body, sha)
        assert registry.list_clips().total == 0
        assert [p for p in (tmp_path / "store").rglob("*") if p.is_file()] == []
        intake.store("bus-07", clip_id, body, sha)
        assert intake.stored_sha256("bus-07", clip_id) == sha
    finally:
        registry.dispose()


def test_the_openapi_422_detail_is_what_is_returned(sqlite_api, clip_bytes):
    """FastAPI's own 422 (a missing header) has a list as its detail, the clip's a sentence:
    the document says both, and each answer validates against it."""
    import jsonschema

    doc = sqlite_api.client.get("/openapi.json").json()
    schema = doc["paths"]["/clips"]["post"]["responses"]["422"]["content"]["application/json"]
    resolver = {"components": doc["components"], **schema["schema"]}
    r = sqlite_api.client.post("/clips", content=b"x", headers={"Authorization": "Bearer x"})
    assert r.status_code == 422 and isinstance(r.json()["detail"], list)
    jsonschema.validate(r.json(), resolver)
    r = sqlite_api.post(b"not mcap")
    assert r.status_code == 422 and isinstance(r.json()["detail"], str)
    jsonschema.validate(r.json(), resolver)
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate({"detail": 3}, resolver)


def test_a_budget_sized_bomb_is_refused_and_its_refusal_holds_no_buffers(sqlite_api):
    """The costliest file the scan lets through (it inflates to exactly its budget) is a 422;
    the refusal carries no exception chain, whose frames would keep the inflated chunk alive
    until a garbage collection (the bench's RSS stayed 280 MiB up before this)."""
    from services.ingest.bombs import budget_bomb
    from services.ingest.intake import IntakeError, intake_clip

    body = budget_bomb()
    r = sqlite_api.post(body)
    assert r.status_code == 422 and "not a DTCCL clip" in r.json()["detail"], r.text
    _nothing_left(sqlite_api)
    with pytest.raises(IntakeError) as info:
        intake_clip(
            [body],
            bus_id="bus-07",
            registry=sqlite_api.registry,
            store=sqlite_api.store,
            max_bytes=4 << 20,
            enqueue=sqlite_api.recorder,
        )
    assert info.value.__context__ is None and info.value.__cause__ is None
    _nothing_left(sqlite_api)


def test_failed_authentications_are_rate_limited_per_client(sqlite_api, clip_bytes):
    """After 10 failures in the window the client gets 429 + Retry-After, before its token is
    checked (even a right one); once the oldest failure is a window old it may try again."""
    from services.registry.access import FailureThrottle

    now = [1000.0]
    sqlite_api.app.state.services.throttle = FailureThrottle(10, 60.0, clock=lambda: now[0])
    body = clip_bytes(0)
    for i in range(10):
        now[0] += 1
        assert sqlite_api.post(body, token=f"guess-{i}").status_code == 401
    r = sqlite_api.post(body)  # the right token, too late
    assert r.status_code == 429, r.text
    assert r.headers["Retry-After"] == "51"  # the first failure (t=1001) leaves at t=1061
    assert "too many failed authentications" in r.json()["detail"]
    _nothing_left(sqlite_api)
    now[0] = 1061.5
    assert sqlite_api.post(body).status_code == 201


def test_the_throttle_forgets_the_least_recent_clients_first():
    from services.registry.access import FailureThrottle

    t = FailureThrottle(1, 60.0, max_clients=2, clock=lambda: 0.0)
    for client in ("a", "b", "c"):
        t.failed(client)
    assert t.retry_after("a") is None  # forgotten: the table holds two clients
    assert t.retry_after("b") == 60 and t.retry_after("c") == 60
