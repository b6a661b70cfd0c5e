"""MCAP recording and replay of a namespace, as ROS 2 bags (profile ``ros2``, CDR messages with
their ``ros2msg`` schemas), so Foxglove Studio and the ROS 2 tools open them.

Samples are written as they arrived, bytes unchanged: topic ``/<key>``, log time = arrival,
publish time = the sender's stamp, sequence = the sender's sequence number. Replay publishes
them again on the same keys with the original spacing in time.

A recorder killed or cut from power loses at most its last ``flush_every_s`` (1 s): the chunk
in progress is closed and synced to disk that often. Such a file has no summary at its end;
:func:`read_messages` reads it up to its last complete chunk.
"""

from __future__ import annotations

import os
import struct
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from robot_bridge import protocol
from robot_bridge.errors import UserError
from robot_bridge.node import Inbox
from robot_bridge.protocol import Keys


@dataclass
class RecordStats:
    messages: int = 0
    skipped: int = 0  # not CDR of a known type
    bytes: int = 0


def _schema_text(msgtype: str) -> bytes:
    text, _ = protocol.typestore().generate_msgdef(msgtype, ros_version=2)
    return text.encode()


class Recorder:
    """Subscribes to ``<ns>/**`` and writes what arrives to an MCAP file."""

    def __init__(self, session, keys: Keys, path: str | Path, flush_every_s: float = 1.0):
        from mcap.writer import Writer

        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "wb")
        self.writer = Writer(self._file)
        self.writer.start(profile="ros2", library="dqnbot")
        self.schemas: dict[str, int] = {}
        self.channels: dict[str, int] = {}
        self.stats = RecordStats()
        self.flush_every_s = flush_every_s
        self._unflushed = 0
        self._flushed_at = time.monotonic()
        self.inbox = Inbox(maxsize=65536)
        self.subscriber = session.declare_subscriber(keys.all, self.inbox.subscriber(None))

    def drain(self, timeout: float = 0.05) -> int:
        """Write everything waiting (blocking up to ``timeout`` for the first sample)."""
        written = 0
        item = self.inbox.get(timeout)
        while item is not None:
            self._write(item)
            written += 1
            item = self.inbox.get(0.0)
        self._unflushed += written
        if self._unflushed and time.monotonic() - self._flushed_at >= self.flush_every_s:
            self.sync()
        return written

    def sync(self) -> None:
        """Close the chunk in progress and put everything written so far on the disk."""
        self.writer.flush()
        os.fsync(self._file.fileno())
        self._unflushed, self._flushed_at = 0, time.monotonic()

    def _write(self, item) -> None:
        encoding, _, msgtype = item.encoding.partition(";")
        if encoding != "application/cdr" or msgtype not in protocol.typestore().types:
            self.stats.skipped += 1
            return
        if msgtype not in self.schemas:
            self.schemas[msgtype] = self.writer.register_schema(msgtype, "ros2msg", _schema_text(msgtype))
        topic = "/" + item.topic
        if topic not in self.channels:
            self.channels[topic] = self.writer.register_channel(topic, "cdr", self.schemas[msgtype])
        received = time.time_ns()
        try:
            meta = protocol.unpack_meta(item.attachment)
            stamp, sequence = meta.stamp_ns, meta.seq & 0xFFFFFFFF
        except protocol.ProtocolError:
            stamp, sequence = received, 0
        self.writer.add_message(self.channels[topic], log_time=received, data=item.payload, publish_time=stamp, sequence=sequence)
        self.stats.messages += 1
        self.stats.bytes += len(item.payload)

    def close(self) -> None:
        self.subscriber.undeclare()
        self.drain(0.0)
        self.writer.finish()
        self._file.close()


def read_messages(path: str | Path) -> tuple[Iterator, bool]:
    """The messages of a recording, in log-time order, and whether the file was closed.

    A file that was not closed (its recorder killed) has no summary: it is read in file order,
    which is arrival order, up to its last complete chunk. Anything that is not MCAP raises
    :class:`UserError`.
    """
    from mcap.exceptions import McapError
    from mcap.reader import NonSeekingReader, make_reader
    from mcap.writer import MCAP0_MAGIC

    unreadable = (McapError, struct.error, EOFError, OSError)  # a truncated file fails inside mcap's reads
    path = Path(path)
    if not path.is_file():
        raise UserError(f"{path}: no such recording")
    with open(path, "rb") as f:
        if f.read(len(MCAP0_MAGIC)) != MCAP0_MAGIC:
            raise UserError(f"{path}: not a readable MCAP file (it does not start with MCAP's magic bytes)")
        f.seek(0)
        try:
            closed = make_reader(f).get_summary() is not None
        except unreadable:
            closed = False

    def messages():
        with open(path, "rb") as f:
            try:
                if closed:
                    yield from make_reader(f).iter_messages(log_time_order=True)
                    return
                yielded = False
                for message in NonSeekingReader(f).iter_messages(log_time_order=False):
                    yielded = True
                    yield message
            except unreadable as error:
                if closed or not yielded:
                    raise UserError(f"{path}: not a readable MCAP file ({str(error) or type(error).__name__})") from None
                # the unfinished chunk of an unclosed file: everything before it has been read

    return messages(), closed


def replay(session, messages, speed: float = 1.0, namespace: tuple[str, str] | None = None, should_stop=lambda: False) -> int:
    """Publish a recording's messages (from :func:`read_messages`) again, spaced as recorded;
    returns how many were sent.

    ``namespace = (old, new)`` moves keys from one robot namespace to another.
    """
    import zenoh

    publishers: dict[str, object] = {}
    sent = 0
    start_wall = start_log = None
    try:
        for schema, channel, message in messages:
            if should_stop():
                break
            key = channel.topic.lstrip("/")
            if namespace is not None and (key == namespace[0] or key.startswith(namespace[0] + "/")):
                key = namespace[1] + key[len(namespace[0]) :]
            if key not in publishers:
                encoding = zenoh.Encoding(protocol.encoding_for(schema.name)) if schema is not None else None
                publishers[key] = session.declare_publisher(key, encoding=encoding)
            if start_wall is None:
                start_wall, start_log = time.monotonic(), message.log_time
            delay = (message.log_time - start_log) / 1e9 / speed - (time.monotonic() - start_wall)
            if delay > 0:
                time.sleep(delay)
            publishers[key].put(message.data, attachment=protocol.pack_meta(message.sequence, message.publish_time))
            sent += 1
    finally:
        for publisher in publishers.values():
            publisher.undeclare()
    return sent
