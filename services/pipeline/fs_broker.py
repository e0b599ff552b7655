"""kombu's ``filesystem://`` transport with atomic message files.

kombu (5.x) creates a message file under its final name and then writes the payload into it.
A worker polling the same folder can take the file in between (it moves the file away and
reads it), read an empty or partial payload, and die on the JSON error: seen in CI as a replay
worker that exited while ingest was enqueuing clips. Here a message is written to a hidden
temp file beside its final name and renamed into place (``dtccl.atomic``), so a reader sees
a whole message or none; kombu's reader skips the temp files (their names do not end in
``.<queue>.msg``).

A payload that still fails to decode (a file dropped in by another writer) is logged and
skipped instead of ending the worker's consumer loop. A worker takes a message by renaming it
into the broker's ``processed`` folder (one winner), not by kombu's move to the system temp
folder (a copy and a delete when that lies on another filesystem).

The exchange tables (``control/<exchange>.exchange``: which queues an exchange routes to, read
on every publish) had the same flaw: kombu creates the file empty, and only then locks it and
writes. A second worker binding its queues at the same moment opened the empty file, read it
and died on the JSON error (seen in CI: the gate worker exited at start-up beside the replay
worker). Here a change to a table is a read-modify-write under an exclusive lock on a separate
``<exchange>.exchange.lock`` file, and the new table is renamed into place, so a reader (which
takes no lock) always sees a whole table.
"""

from __future__ import annotations

import contextlib
import fcntl
import logging
import os
import uuid
from collections.abc import Callable, Iterator
from functools import cached_property
from json import JSONDecodeError
from queue import Empty
from time import monotonic
from typing import Any

from kombu.exceptions import ChannelError
from kombu.transport import filesystem
from kombu.utils.encoding import bytes_to_str, str_to_bytes
from kombu.utils.json import dumps, loads

from dtccl.atomic import atomic_file

log = logging.getLogger(__name__)

Table = list[filesystem.exchange_queue_t]

# What Celery's ``broker_transport`` names for a ``filesystem://`` broker URL.
TRANSPORT_PATH = "services.pipeline.fs_broker:Transport"


class Channel(filesystem.Channel):
    # kombu's filesystem Channel names the parameter ``payload``, its base ``message``.
    def _put(self, queue: str, payload: Any, **kwargs: Any) -> None:  # type: ignore[override]
        # kombu's name scheme: it orders messages by the time prefix, and matches the queue by
        # everything after the first dot.
        name = f"{round(monotonic() * 1000)}_{uuid.uuid4()}.{queue}.msg"
        try:
            with atomic_file(os.path.join(self.data_folder_out, name)) as f:
                f.write(str_to_bytes(dumps(payload)))
        except OSError as exc:
            raise ChannelError(f"Cannot add file {name!r} to directory") from exc

    def _get(self, queue: str, timeout: float | None = None) -> Any:
        """Take the oldest message of ``queue``. kombu moves the file to the system temp
        folder, which on another filesystem is a copy and a delete: not one step, and a
        second worker with its own temp folder could take the same message. A rename into
        the broker's own ``processed`` folder has exactly one winner."""
        wanted = f"{queue}.msg"
        for name in sorted(os.listdir(self.data_folder_in)):
            if name.partition(".")[2] != wanted:
                continue
            taken = os.path.join(self._taken_folder, name)
            try:
                os.rename(os.path.join(self.data_folder_in, name), taken)
            except FileNotFoundError:
                continue  # another worker took it first
            except OSError as exc:
                raise ChannelError(f"Cannot take {name!r} from the queue folder") from exc
            try:
                with open(taken, "rb") as f:
                    payload = f.read()
                os.remove(taken)
            except OSError as exc:
                raise ChannelError(f"Cannot read {taken!r}") from exc
            try:
                return loads(bytes_to_str(payload))
            except (JSONDecodeError, UnicodeDecodeError) as exc:
                log.error("dropped an undecodable message on queue %r: %s", queue, exc)
                continue
        raise Empty()

    @cached_property
    def _taken_folder(self) -> str:
        """The processed folder, made once: were it missing, every rename in ``_get`` would
        fail as if another worker had taken the message."""
        os.makedirs(self.processed_folder, exist_ok=True)
        return self.processed_folder

    # -- exchange tables ------------------------------------------------------------------
    @contextlib.contextmanager
    def _table_lock(self, exchange: str) -> Iterator[None]:
        """Hold the exchange's writer lock; the lock lives in its own file because the table
        file itself is replaced on every change."""
        table = self._exchange_file(exchange)
        self.control_folder.mkdir(parents=True, exist_ok=True)
        fd = os.open(f"{table}.lock", os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX)
            yield
        finally:
            os.close(fd)  # closing releases the lock

    def get_table(self, exchange: str) -> Table:
        """The table as last renamed into place (no lock: it is never half-written)."""
        file = self._exchange_file(exchange)
        try:
            raw = file.read_bytes()
        except FileNotFoundError:
            return []
        except OSError as exc:
            raise ChannelError(f"Cannot open {file}") from exc
        try:
            return [filesystem.exchange_queue_t(*q) for q in loads(bytes_to_str(raw))]
        except (JSONDecodeError, UnicodeDecodeError, TypeError) as exc:
            # Only a foreign writer (kombu's stock transport on the same folder) leaves this;
            # the queues bound through it are lost, and the workers' next bind restores them.
            log.error("exchange table %s is unreadable (%s); treating it as empty", file, exc)
            return []

    def _edit_table(self, exchange: str, edit: Callable[[Table], Table]) -> None:
        """Replace the table with ``edit(table)`` under the writer lock (unless unchanged)."""
        with self._table_lock(exchange):
            queues = self.get_table(exchange)
            edited = edit(queues)
            if edited == queues:
                return
            file = self._exchange_file(exchange)
            try:
                with atomic_file(file) as f:
                    f.write(str_to_bytes(dumps(edited)))
            except OSError as exc:
                raise ChannelError(f"Cannot write {file}") from exc

    @staticmethod
    def _entry(routing_key: str, pattern: str, queue: str) -> filesystem.exchange_queue_t:
        return filesystem.exchange_queue_t(routing_key or "", pattern or "", queue or "")

    def _queue_bind(self, exchange: str, routing_key: str, pattern: str, queue: str) -> None:
        entry = self._entry(routing_key, pattern, queue)
        self._edit_table(exchange, lambda qs: qs if entry in qs else [entry, *qs])

    def _delete(  # type: ignore[override]
        self, queue: str, exchange: str, routing_key: str, pattern: str, *args: Any, **kwargs: Any
    ) -> None:
        # The grandparent drops the queue's own state; kombu's parent would then edit the
        # table in place.
        super(filesystem.Channel, self)._delete(
            queue, exchange, routing_key, pattern, *args, **kwargs
        )
        entry = self._entry(routing_key, pattern, queue)
        self._edit_table(exchange, lambda qs: [q for q in qs if q != entry])


class Transport(filesystem.Transport):
    Channel = Channel


__all__ = ["TRANSPORT_PATH", "Channel", "Transport"]
