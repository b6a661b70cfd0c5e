"""What every zenoh node here shares: ``Node``, an inbox fed by callbacks, publishers, counters.

Callbacks only copy a sample's bytes into the inbox; the node's own loop decodes and acts,
so no zenoh call ever runs inside a callback. Because they do so little, they run directly
on zenoh's receive thread (``indirect=False``, marked unstable in zenoh-python 1.x) instead
of being handed to a second Python thread first: one thread hand-over per sample, not two.
Publishers are declared once and reused.
"""

from __future__ import annotations

import collections
import contextlib
import sys
import threading
import time
from dataclasses import dataclass, field

from robot_bridge import protocol
from robot_bridge.errors import UserError
from robot_bridge.protocol import Keys, Meta, ProtocolError


@dataclass
class Incoming:
    topic: str  # the name the node gave the subscription: "cmd_vel", "estop", "reset", ...
    payload: bytes
    encoding: str
    attachment: bytes | None
    query: object = None  # for queries: the zenoh Query, to reply to from the loop
    arrived: float = field(default_factory=time.perf_counter)  # when zenoh handed it over


class Inbox:
    """Samples handed over by zenoh's threads, read oldest first by the node's one loop.

    A deque and a lock that a new sample releases, not ``queue.SimpleQueue``: when a signal
    handler runs during ``SimpleQueue.get(timeout=...)`` and ends after the deadline, that get
    goes on waiting with no timeout (CPython 3.7-3.13), so a node stopped by SIGTERM between
    messages would never exit. ``queue.Queue`` waits correctly but costs about twice as much
    per hand-over; a lock's timed acquire is as cheap as SimpleQueue and keeps its deadline.
    """

    def __init__(self, maxsize: int = 8192):
        self.items: collections.deque[Incoming] = collections.deque()
        self.maxsize = maxsize
        self.overflow = 0
        self._arrived = threading.Lock()  # released by each new sample, taken by a waiting get
        self._arrived.acquire()

    def subscriber(self, topic: str | None):
        """A handler that queues samples as ``topic`` (None: the sample's own key)."""
        import zenoh

        def on_sample(sample) -> None:
            attachment = sample.attachment
            name = str(sample.key_expr) if topic is None else topic
            self.put(Incoming(name, sample.payload.to_bytes(), str(sample.encoding), None if attachment is None else attachment.to_bytes()))

        return zenoh.handlers.Callback(on_sample, indirect=False)

    def queryable(self, topic: str):
        import zenoh

        def on_query(query) -> None:
            payload, attachment = query.payload, query.attachment
            encoding = query.encoding
            self.put(
                Incoming(
                    topic, b"" if payload is None else payload.to_bytes(), "" if encoding is None else str(encoding),
                    None if attachment is None else attachment.to_bytes(), query,
                )
            )  # fmt: skip

        return zenoh.handlers.Callback(on_query, indirect=False)

    def put(self, item: Incoming) -> None:
        """Queue a sample (from zenoh's threads, or any other); counted and dropped when full."""
        if len(self.items) >= self.maxsize:
            self.overflow += 1
            return
        self.items.append(item)
        if self._arrived.locked():
            with contextlib.suppress(RuntimeError):  # another thread's sample released it first
                self._arrived.release()

    def get(self, timeout: float) -> Incoming | None:
        """The oldest sample, waiting up to ``timeout`` seconds for one; None if none came."""
        deadline = time.monotonic() + timeout
        while not self.items:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return None
            self._arrived.acquire(timeout=remaining)
        return self.items.popleft()


@dataclass
class Counters:
    rejected: int = 0  # malformed: wrong type, size, encoding, garbage
    out_of_order: int = 0
    stale: int = 0
    overflow: int = 0
    last_reject: str = ""
    by_topic: dict = field(default_factory=dict)  # rejected samples per topic
    decoded: dict = field(default_factory=dict)  # well-formed samples per topic (the gate may still drop them)

    def received(self, topic: str) -> int:
        """Every sample of ``topic`` that reached the node's loop, well-formed or not."""
        return self.by_topic.get(topic, 0) + self.decoded.get(topic, 0)

    def reject(self, topic: str, error: Exception) -> None:
        self.by_topic[topic] = self.by_topic.get(topic, 0) + 1
        self.last_reject = f"{topic}: {error}"
        self.rejected += 1  # last: whoever sees the total sees the rest of this reject too


class Publishers:
    """One declared publisher per topic, each with its CDR encoding, that publish one step's
    messages together, in the order of ``topics``. The first goes out at once (zenoh's express
    mode), so that a subscriber acting on it (the runtime, on the camera) starts at once; zenoh
    holds each of the others back to batch it with the next, up to the last, which is express
    again and takes the batch with it. A step leaves in at most two writes: five separate ones
    cost a lockstep round trip on loopback about 0.25 ms more (docs/benchmarks.md). Samples
    are never dropped under congestion: lockstep needs every one of them."""

    def __init__(self, session, keys: Keys, topics: tuple[str, ...]):
        import zenoh

        self.topics = topics
        self.publishers = {
            topic: session.declare_publisher(
                getattr(keys, topic), encoding=zenoh.Encoding(protocol.encoding_for(protocol.TOPIC_TYPES[topic])),
                express=topic in (topics[0], topics[-1]), congestion_control=zenoh.CongestionControl.BLOCK,
            )
            for topic in topics
        }  # fmt: skip

    def put(self, messages: dict[str, object], meta: Meta) -> int:
        """Publish one message per topic, all with ``meta`` as their attachment; returns their size in bytes.

        Every topic must have its message: one left out could leave the others waiting in zenoh's batch."""
        if messages.keys() != set(self.topics):
            raise ValueError(f"one message per topic of {self.topics}, got {tuple(messages)}")
        attachment, size = meta.attachment(), 0
        for topic in self.topics:
            payload, _ = protocol.encode(messages[topic])
            self.publishers[topic].put(payload, attachment=attachment)
            size += len(payload)
        return size

    def undeclare(self) -> None:
        for publisher in self.publishers.values():
            publisher.undeclare()


def decode_incoming(item: Incoming, topic_type: str, counters: Counters, check=None) -> tuple[object, Meta] | None:
    """The message and its meta, or None (counted as a reject) if the sample is malformed or
    ``check(message)`` refuses it (raising a UserError: a camera of the wrong size)."""
    try:
        meta = protocol.unpack_meta(item.attachment)
        message = protocol.decode(item.payload, item.encoding, topic_type)
        if check is not None:
            check(message)
    except (ProtocolError, UserError) as error:
        counters.reject(item.topic, error)
        return None
    counters.decoded[item.topic] = counters.decoded.get(item.topic, 0) + 1
    return message, meta


def decode_estop(item: Incoming, counters: Counters) -> bool | None:
    """What an e-stop sample asks: True to stop, False to release, None if it is malformed
    (counted as a reject). Stopping is always easy: any well-formed Bool true stops
    (``protocol.asks_to_stop``), from whoever the zenoh access control lets publish. Releasing
    takes what every command takes: a CDR Bool false, its encoding and a dqnbot attachment."""
    if protocol.asks_to_stop(item.payload):
        counters.decoded[item.topic] = counters.decoded.get(item.topic, 0) + 1
        return True
    decoded = decode_incoming(item, protocol.BOOL, counters)
    return None if decoded is None else bool(decoded[0].value)


class Node:
    """A zenoh node: its subscriptions feed one ``Inbox`` (read by the node's own loop), its
    samples are counted in ``Counters``, its publishers are declared once, and a liveliness
    token, declared once the rest is up (``announce``), says it is ready. ``close()``, or
    leaving a ``with`` block, undeclares all of it, the token first."""

    def __init__(self, session, keys: Keys):
        self.session, self.keys = session, keys
        self.inbox = Inbox()
        self.counters = Counters()
        self._declared: list = []
        self._token = None

    def announce(self, name: str) -> None:
        """Declare the liveliness token ``<ns>/alive/<name>``: the node is ready."""
        self._token = self.session.liveliness().declare_token(self.keys.alive(name))

    def subscribe(self, *topics: str) -> None:
        """Feed the inbox with each topic's samples, each named by its topic."""
        for topic in topics:
            self._declared.append(self.session.declare_subscriber(getattr(self.keys, topic), self.inbox.subscriber(topic)))

    def serve(self, topic: str) -> None:
        """Feed the inbox with the queries on ``topic``'s key, for the loop to answer."""
        self._declared.append(self.session.declare_queryable(getattr(self.keys, topic), self.inbox.queryable(topic)))

    def publishers(self, *topics: str) -> Publishers:
        publishers = Publishers(self.session, self.keys, topics)
        self._declared.append(publishers)
        return publishers

    def close(self) -> None:
        if self._token is not None:
            self._token.undeclare()
            self._token = None
        while self._declared:
            self._declared.pop().undeclare()

    def __enter__(self):
        return self

    def __exit__(self, *_) -> None:
        self.close()


class StatusLine:
    """A line on stderr every ``every_s`` seconds."""

    def __init__(self, name: str, every_s: float = 5.0, stream=None):
        self.name, self.every_s = name, every_s
        self.stream = sys.stderr if stream is None else stream  # looked up now, not when the module was imported
        self.last = time.monotonic()

    def due(self) -> bool:
        return self.every_s > 0 and time.monotonic() - self.last >= self.every_s

    def print(self, text: str) -> None:
        self.last = time.monotonic()
        print(f"{self.name}: {text}", file=self.stream, flush=True)
