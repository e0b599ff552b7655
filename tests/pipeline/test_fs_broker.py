"""The embedded broker's transport: a worker never reads a message that is still being written.

kombu's stock ``filesystem://`` transport loses such messages (a worker that takes a file
between its creation and its write reads an empty payload and dies on the JSON error; with
2 MB payloads, 16 of 200 in a trial on the development machine; the second test below
failed 3 runs of 3 against it). These tests drive a real
writer and a real polling reader on one folder.
"""

from __future__ import annotations

import logging
import threading
import time
from pathlib import Path
from queue import Empty

from kombu import Connection

from services.pipeline.celery_app import broker_transport_options, create_celery
from services.pipeline.config import PipelineSettings
from services.pipeline.fs_broker import TRANSPORT_PATH, Transport


def _connection(settings: PipelineSettings) -> Connection:
    return Connection(
        "filesystem://",
        transport=TRANSPORT_PATH,
        transport_options=broker_transport_options(settings),
    )


def test_the_pipeline_app_uses_the_atomic_transport(tmp_path):
    app = create_celery(PipelineSettings(data_dir=tmp_path))
    with app.connection_for_write() as conn:
        assert isinstance(conn.transport, Transport)


def test_a_polling_reader_gets_every_message_whole_while_they_are_written(tmp_path):
    settings = PipelineSettings(data_dir=tmp_path)
    n, body = 100, "x" * 1_000_000
    got: list[bool] = []
    errors: list[BaseException] = []

    def read() -> None:
        with _connection(settings) as conn:
            channel = conn.default_channel
            deadline = time.monotonic() + 60
            while len(got) < n and time.monotonic() < deadline:
                try:
                    got.append(channel._get("replay")["body"] == body)
                except Empty:
                    pass
                except Exception as exc:  # the stock transport raises JSONDecodeError here
                    errors.append(exc)
                    return

    reader = threading.Thread(target=read)
    reader.start()
    with _connection(settings) as conn:
        for _ in range(n):
            conn.default_channel._put("replay", {"body": body})
    reader.join()

    assert errors == []
    assert got == [True] * n
    assert list((tmp_path / "broker" / "queue").iterdir()) == []  # no temp files left


def test_an_undecodable_file_is_skipped_and_the_next_message_delivered(tmp_path, caplog):
    settings = PipelineSettings(data_dir=tmp_path)
    with _connection(settings) as conn:
        channel = conn.default_channel
        queue_dir = Path(broker_transport_options(settings)["data_folder_in"])
        (queue_dir / "0_broken.replay.msg").write_bytes(b"")  # sorts before any real message
        channel._put("replay", {"body": "ok"})
        with caplog.at_level(logging.ERROR, logger="services.pipeline.fs_broker"):
            try:
                channel._get("replay")
                raise AssertionError("the broken file was delivered")
            except Empty:
                pass
        assert "undecodable message on queue 'replay'" in caplog.text
        assert channel._get("replay") == {"body": "ok"}
