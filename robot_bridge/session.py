"""One way to open a zenoh session, from the flags every node shares.

``--namespace``, ``--listen``, ``--connect``, ``--zenoh-config FILE`` (TLS, authentication,
access control: any zenoh JSON5 config) and ``--multicast`` (scouting is off unless asked,
so nodes find each other only through the endpoints given).
"""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass, field
from pathlib import Path

from robot_bridge.errors import UserError
from robot_bridge.protocol import DEFAULT_NAMESPACE, Keys


@dataclass(frozen=True)
class SessionOptions:
    namespace: str = DEFAULT_NAMESPACE
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    zenoh_config: str | None = None
    multicast: bool = False
    mode: str = "peer"
    extra: dict = field(default_factory=dict)  # more config entries, key path -> value

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> "SessionOptions":
        return cls(args.namespace, tuple(args.listen or ()), tuple(args.connect or ()), args.zenoh_config, args.multicast)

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


def zenoh_config(options: SessionOptions):
    import zenoh

    if options.zenoh_config:
        path = Path(options.zenoh_config)
        if not path.is_file():
            raise UserError(f"{path}: no such zenoh config file")
        try:
            config = zenoh.Config.from_file(str(path))
        except Exception as error:
            raise UserError(f"{path}: not a valid zenoh config ({error})") from None
    else:
        config = zenoh.Config()
        config.insert_json5("mode", json.dumps(options.mode))
    if options.listen:
        config.insert_json5("listen/endpoints", json.dumps(list(options.listen)))
    if options.connect:
        config.insert_json5("connect/endpoints", json.dumps(list(options.connect)))
    config.insert_json5("scouting/multicast/enabled", json.dumps(options.multicast))
    for key, value in options.extra.items():
        config.insert_json5(key, json.dumps(value))
    return config


def open_session(options: SessionOptions):
    """A zenoh session; use it as a context manager. Errors (an endpoint in use...) are UserErrors."""
    import zenoh

    try:
        return zenoh.open(zenoh_config(options))
    except zenoh.ZError as error:
        where = ", ".join(options.listen + options.connect) or "the default endpoints"
        raise UserError(f"cannot open a zenoh session on {where}: {error}") from None
