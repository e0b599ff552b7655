"""The embedded broker's transport: a worker never reads a message that is still being written.

kombu's stock ``filesystem://`` transport loses such messages (a worker that takes a file
between its creation and its write reads an empty payload and dies on the JSON error; with
2 MB payloads, 16 of 200 in a trial on the development machine; the second test below
failed 3 runs of 3 against it), and the same for its exchange tables (a worker binding its
queues read the empty table file another worker had just created: seen in CI as the gate
worker exiting at start-up; the binding race below failed 3 runs of 3 against the stock
transport). These tests drive real writers and real polling readers on one folder.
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
            assert channel._get("replay") == {"body": "ok"}
        assert "undecodable message on queue 'replay'" in caplog.text
        assert list(queue_dir.iterdir()) == []
        try:
            channel._get("replay")
            raise AssertionError("a message was delivered twice")
        except Empty:
            pass


def test_two_workers_taking_from_one_queue_get_each_message_exactly_once(tmp_path):
    settings = PipelineSettings(data_dir=tmp_path)
    n = 400
    with _connection(settings) as conn:
        for i in range(n):
            conn.default_channel._put("replay", {"i": i})
    got: list[list[int]] = [[], []]

    def take(into: list[int]) -> None:
        with _connection(settings) as conn:
            while True:
                try:
                    into.append(conn.default_channel._get("replay")["i"])
                except Empty:
                    return

    workers = [threading.Thread(target=take, args=(g,)) for g in got]
    for w in workers:
        w.start()
    for w in workers:
        w.join()
    assert sorted(got[0] + got[1]) == list(range(n))
    assert list((tmp_path / "broker" / "processed").iterdir()) == []


def _bind_everywhere(
    transport: str,
    settings: PipelineSettings,
    queue: str,
    exchanges: list[str],
    errors: list[BaseException],
) -> None:
    conn = Connection(
        "filesystem://", transport=transport, transport_options=broker_transport_options(settings)
    )
    with conn:
        channel = conn.default_channel
        try:
            for exchange in exchanges:
                channel._queue_bind(exchange, queue, "", queue)
                channel.get_table(exchange)  # a publisher's read beside the other binders
        except Exception as exc:  # the stock transport raises JSONDecodeError here
            errors.append(exc)


def _race_binders(
    transport: str, settings: PipelineSettings
) -> tuple[list[BaseException], list[str]]:
    """Four workers start at once and bind their queues to the same fresh exchanges, as
    Celery workers do at start-up."""
    exchanges = [f"ex{i}" for i in range(400)]
    queues = ["replay", "augment", "train", "gate"]
    errors: list[BaseException] = []
    threads = [
        threading.Thread(target=_bind_everywhere, args=(transport, settings, q, exchanges, errors))
        for q in queues
    ]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    return errors, exchanges


def test_workers_binding_at_once_never_read_a_half_written_exchange_table(tmp_path):
    # Three rounds: kombu's stock transport failed about 2 rounds in 3 on the development
    # machine (a binder read the empty file another had just created).
    for round_ in range(3):
        settings = PipelineSettings(data_dir=tmp_path / f"round{round_}")
        errors, exchanges = _race_binders(TRANSPORT_PATH, settings)
        assert errors == []
        with _connection(settings) as conn:
            for exchange in exchanges:
                bound = sorted(q.queue for q in conn.default_channel.get_table(exchange))
                assert bound == ["augment", "gate", "replay", "train"], exchange
        control = Path(broker_transport_options(settings)["control_folder"])
        assert not [p for p in control.iterdir() if p.name.endswith(".tmp")]


def test_unbinding_removes_only_that_queue_from_the_table(tmp_path):
    settings = PipelineSettings(data_dir=tmp_path)
    with _connection(settings) as conn:
        channel = conn.default_channel
        for queue in ("replay", "gate"):
            channel._queue_bind("celery", queue, "", queue)
        channel._queue_bind("celery", "gate", "", "gate")  # binding twice adds nothing
        channel._delete("gate", "celery", "gate", "")
        assert [q.queue for q in channel.get_table("celery")] == ["replay"]
        channel._delete("gate", "nowhere", "gate", "")  # an unknown exchange is no error
        assert channel.get_table("nowhere") == []
