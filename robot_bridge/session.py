"""One way to open a zenoh session, from the flags every node shares.

``--namespace``, ``--listen``, ``--connect``, ``--zenoh-config FILE`` (TLS, authentication,
access control: any zenoh JSON5 config), ``--multicast`` (scouting is off unless asked,
so nodes find each other only through the endpoints given) and ``--low-latency``; beside them,
``--cpus``, ``--batch-scheduling`` and ``--keep-cpus-awake`` (``robot_bridge.scheduling``),
which every node takes too.

``--low-latency`` turns on zenoh's low-latency unicast transport: each sample is written to
the socket by the thread that puts it, without the batching pipeline and QoS queues. A peer
without it falls back to the normal transport. It does not fragment, so no sample may exceed
``LOW_LATENCY_MAX_BYTES``; nodes that publish camera images check theirs at start
(``SessionOptions.check_camera_images``).
"""

from __future__ import annotations

import argparse
import json
import re
from dataclasses import dataclass, field
from pathlib import Path

from robot_bridge.errors import UserError
from robot_bridge.protocol import DEFAULT_NAMESPACE, CameraFrame, Keys
from robot_bridge.scheduling import parse_cpus

# zenoh batches are at most 65,535 bytes; leave room for the message and batch headers.
LOW_LATENCY_MAX_BYTES = 65_000

ENDPOINT = re.compile(r"[a-z][a-z0-9-]*/\S+")  # <protocol>/<address>[?<metadata>][#<config>]
RUST_SOURCE_LOCATION = re.compile(r" at \S+\.rs:\d+\.?")


def _zenoh_error_text(error: Exception) -> str:
    """A zenoh error in its own words, without the Rust source locations it carries."""
    return RUST_SOURCE_LOCATION.sub("", str(error))


@dataclass(frozen=True)
class SessionOptions:
    namespace: str = DEFAULT_NAMESPACE
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    zenoh_config: str | None = None
    multicast: bool = False
    mode: str = "peer"
    low_latency: bool = False
    extra: dict = field(default_factory=dict)  # more config entries, key path -> value

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> SessionOptions:
        return cls(args.namespace, tuple(args.listen or ()), tuple(args.connect or ()), args.zenoh_config, args.multicast,
                   low_latency=args.low_latency)  # fmt: skip

    @property
    def endpoints_text(self) -> str:
        """The endpoints given, for a message: "tcp/...:7447, ..." or "the default endpoints"."""
        return ", ".join(self.listen + self.connect) or "the default endpoints"

    def check_camera_images(self, image_shape: tuple[int, int, int]) -> None:
        """Refuse, before starting, camera images the low-latency transport cannot carry."""
        if not self.low_latency:
            return
        nbytes = CameraFrame.sample_bytes(image_shape)
        if nbytes > LOW_LATENCY_MAX_BYTES:
            raise UserError(
                f"--low-latency carries samples up to {LOW_LATENCY_MAX_BYTES:,} bytes (zenoh's low-latency transport does not "
                f"fragment), but the camera's images are {nbytes:,} bytes: drop --low-latency or make them smaller"
            )

    @property
    def keys(self) -> Keys:
        return Keys(self.namespace)


def add_session_arguments(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("zenoh")
    group.add_argument("--namespace", default=DEFAULT_NAMESPACE, help=f"key prefix of the robot (default {DEFAULT_NAMESPACE})")
    group.add_argument("--listen", action="append", metavar="ENDPOINT", help="endpoint to listen on, e.g. tcp/0.0.0.0:7447 (repeatable)")
    group.add_argument("--connect", action="append", metavar="ENDPOINT", help="endpoint to connect to, e.g. tcp/192.168.1.20:7447 (repeatable)")
    group.add_argument("--zenoh-config", metavar="FILE", help="a zenoh JSON5 config (TLS, authentication, access control); flags apply on top")
    group.add_argument("--multicast", action="store_true", help="also discover peers by UDP multicast scouting (off by default)")
    group.add_argument("--low-latency", action="store_true",
                       help=f"zenoh's low-latency transport: lower latency, no QoS priorities, samples up to {LOW_LATENCY_MAX_BYTES:,} bytes; "
                            "peers without it fall back to the normal transport")  # fmt: skip
    process = parser.add_argument_group("process")
    process.add_argument("--cpus", type=_cpus, metavar="LIST",
                         help="run this process on these CPUs only, e.g. 0 or 0-1; a lockstep sim and the process driving it "
                              "are fastest on one shared core (docs/protocol.md)")  # fmt: skip
    process.add_argument("--batch-scheduling", action="store_true",
                         help="Linux's SCHED_BATCH: this process's threads, once woken, wait for the running thread to block "
                              "instead of preempting it; for lockstep on one core (the driving process so too), not for a robot "
                              "in real time")  # fmt: skip
    process.add_argument("--keep-cpus-awake", action="store_true",
                         help="while this process runs, idle CPUs poll instead of halting (Linux PM QoS; needs root): "
                              "messages wake threads sooner, for more power, or host CPU time on a VM (docs/protocol.md)")  # fmt: skip


def _cpus(text: str) -> frozenset[int]:
    try:
        return parse_cpus(text)
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


def zenoh_config(options: SessionOptions):
    import zenoh

    if options.zenoh_config:
        path = Path(options.zenoh_config)
        if not path.is_file():
            raise UserError(f"{path}: no such zenoh config file")
        try:
            config = zenoh.Config.from_file(str(path))
        except Exception as error:
            raise UserError(f"{path}: not a valid zenoh config ({_zenoh_error_text(error)})") from None
    else:
        config = zenoh.Config()
        config.insert_json5("mode", json.dumps(options.mode))
    for flag, endpoints in (("--listen", options.listen), ("--connect", options.connect)):
        for endpoint in endpoints:
            if not ENDPOINT.fullmatch(endpoint):
                raise UserError(f"{flag} {endpoint}: an endpoint is PROTOCOL/ADDRESS, e.g. tcp/127.0.0.1:7447")
    if options.listen:
        config.insert_json5("listen/endpoints", json.dumps(list(options.listen)))
    if options.connect:
        config.insert_json5("connect/endpoints", json.dumps(list(options.connect)))
    config.insert_json5("scouting/multicast/enabled", json.dumps(options.multicast))
    if options.low_latency:
        config.insert_json5("transport/unicast/lowlatency", "true")
        config.insert_json5("transport/unicast/qos/enabled", "false")  # the low-latency transport has no QoS queues
    for key, value in options.extra.items():
        config.insert_json5(key, json.dumps(value))
    return config


def open_session(options: SessionOptions):
    """A zenoh session; use it as a context manager. Errors (an endpoint in use...) are UserErrors."""
    import zenoh

    try:
        return zenoh.open(zenoh_config(options))
    except zenoh.ZError as error:
        raise UserError(f"cannot open a zenoh session on {options.endpoints_text}: {_zenoh_error_text(error)}") from None
