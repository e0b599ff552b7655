"""The content-addressed filesystem store: keys, sharding, atomic publish, verified reads."""

from __future__ import annotations

import hashlib

import pytest

from services.store import (
    CorruptObjectError,
    FilesystemObjectStore,
    ObjectNotFoundError,
    ObjectTooLargeError,
)


def _files(root):
    return sorted(p.relative_to(root).as_posix() for p in root.rglob("*") if p.is_file())


def test_put_get_sharded_and_idempotent(tmp_path):
    store = FilesystemObjectStore(tmp_path)
    data = b"a clip" * 1000
    key = store.put_bytes(data)
    assert key == hashlib.sha256(data).hexdigest()
    assert _files(tmp_path) == [f"objects/{key[:2]}/{key[2:4]}/{key}"]
    assert store.put_bytes(data) == key and store.exists(key) and store.size(key) == len(data)
    assert store.get_bytes(key) == data
    src = tmp_path / "src.bin"
    src.write_bytes(data)
    assert store.put_file(src) == key
    store.verify(key)
    assert store.delete(key) and not store.delete(key)
    with pytest.raises(ObjectNotFoundError):
        store.get_bytes(key)


def test_staged_bytes_are_invisible_until_published(tmp_path):
    store = FilesystemObjectStore(tmp_path)
    with store.stage([b"abc", b"def"]) as staged:
        assert staged.sha256 == hashlib.sha256(b"abcdef").hexdigest() and staged.size == 6
        assert staged.path.read_bytes() == b"abcdef"
        assert not store.exists(staged.sha256)
    assert _files(tmp_path) == []  # discarded: nothing left
    with pytest.raises(ObjectTooLargeError), store.stage([b"x" * 10, b"y" * 10], max_bytes=15):
        pass
    assert _files(tmp_path) == []
    with pytest.raises(RuntimeError), store.stage(b"abc"):
        raise RuntimeError("validation blew up")
    assert _files(tmp_path) == []


def test_corruption_is_detected_on_read(tmp_path):
    store = FilesystemObjectStore(tmp_path)
    key = store.put_bytes(b"precious")
    store.path_of(key).write_bytes(b"precioux")
    with pytest.raises(CorruptObjectError, match="damaged"):
        store.get_bytes(key)
    with pytest.raises(CorruptObjectError):
        store.verify(key)


def test_keys_are_checked_and_tmp_is_swept(tmp_path):
    store = FilesystemObjectStore(tmp_path)
    for bad in ("../etc/passwd", "A" * 64, "ab"):
        with pytest.raises(ValueError, match="not an object key"):
            store.path_of(bad)
    store.check_writable()
    stray = tmp_path / "tmp" / "stage-crashed.part"
    stray.write_bytes(b"half")
    assert store.sweep_tmp(older_than_s=3600) == 0
    assert store.sweep_tmp(older_than_s=-1) == 1 and not stray.exists()
