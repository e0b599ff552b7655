"""kombu's ``filesystem://`` transport with atomic message files.

kombu (5.x) creates a message file under its final name and then writes the payload into it.
A worker polling the same folder can take the file in between (it moves the file away and
reads it), read an empty or partial payload, and die on the JSON error: seen in CI as a replay
worker that exited while ingest was enqueuing clips. Here a message is written to a hidden
temp file beside its final name and renamed into place (``dtccl.atomic``), so a reader sees
a whole message or none; kombu's reader skips the temp files (their names do not end in
``.<queue>.msg``).

A payload that still fails to decode (a file dropped in by another writer) is logged and
skipped instead of ending the worker's consumer loop.
"""

from __future__ import annotations

import logging
import os
import uuid
from json import JSONDecodeError
from queue import Empty
from time import monotonic
from typing import Any

from kombu.exceptions import ChannelError
from kombu.transport import filesystem
from kombu.utils.encoding import str_to_bytes
from kombu.utils.json import dumps

from dtccl.atomic import atomic_file

log = logging.getLogger(__name__)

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
        try:
            return super()._get(queue)
        except (JSONDecodeError, UnicodeDecodeError) as exc:
            log.error("dropped an undecodable message on queue %r: %s", queue, exc)
            raise Empty() from exc


class Transport(filesystem.Transport):
    Channel = Channel


__all__ = ["TRANSPORT_PATH", "Channel", "Transport"]
