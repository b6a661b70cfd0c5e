"""Hostile samples for a node's subscriptions, encoded by mcap_ros2 (not the project's encoder).

``samples(msgtype, good, count, seed)`` yields (payload, encoding, attachment) in ten kinds,
cycled: random bytes, truncations, bit flips, wrong encodings, no attachment, a 100 kB
frame_id, non-finite numbers, absurd numbers, the wrong message type, and well-formed ones
with fresh sequence numbers (so that a node's counters can be checked to add up).
"""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np
from mcap_ros2._dynamic import serialize_dynamic

from robot_bridge import protocol

KINDS = ("random", "truncated", "bit flips", "wrong encoding", "no attachment", "100 kB frame_id", "non-finite", "absurd", "wrong type", "good")


def encoder(msgtype: str):
    text, _ = protocol.typestore().generate_msgdef(msgtype, ros_version=2)
    return serialize_dynamic(msgtype, text)[msgtype]


def _header(frame_id: str = "") -> dict:
    ns = protocol.now_ns()
    return {"stamp": {"sec": ns // 10**9, "nanosec": ns % 10**9}, "frame_id": frame_id}


def message(msgtype: str, value: float = 0.1, frame_id: str = "", size: tuple[int, int] = (30, 50)) -> dict:
    """A message of ``msgtype`` as mcap_ros2 takes it, its numbers ``value``."""
    if msgtype == protocol.TWIST_STAMPED:
        return {"header": _header(frame_id), "twist": {"linear": {"x": value, "y": 0.0, "z": 0.0}, "angular": {"x": 0.0, "y": 0.0, "z": value}}}
    if msgtype == protocol.BOOL:
        return {"data": False}
    if msgtype == protocol.IMAGE:
        h, w = size
        data = bytes(np.full(h * w * 3, 128, np.uint8)) if (h, w) == (30, 50) else b"\x80" * 300  # other sizes: data that does not fit
        return {"header": _header(frame_id), "height": h, "width": w, "encoding": "rgb8", "is_bigendian": 0, "step": w * 3, "data": data}
    if msgtype == protocol.LASER_SCAN:
        return {
            "header": _header(frame_id), "angle_min": 0.0, "angle_max": 2 * math.pi, "angle_increment": math.pi / 4, "time_increment": 0.0,
            "scan_time": 0.2, "range_min": 0.01, "range_max": 0.7, "ranges": [value] * 8, "intensities": [],
        }  # fmt: skip
    raise ValueError(msgtype)


def samples(msgtype: str, count: int, seed: int = 0, first_seq: int = 10**6) -> Iterator[tuple[str, bytes, str, bytes | None]]:
    """(kind, payload, encoding, attachment) for ``count`` samples; good ones carry rising sequence numbers."""
    rng = np.random.default_rng(seed)
    encode = encoder(msgtype)
    good = encode(message(msgtype))
    other = protocol.FLOAT64 if msgtype != protocol.FLOAT64 else protocol.BOOL
    for i in range(count):
        kind = KINDS[i % len(KINDS)]
        encoding = protocol.encoding_for(msgtype)
        if kind == "random":
            payload = rng.bytes(int(rng.integers(0, 300)))
        elif kind == "truncated":
            payload = good[: int(rng.integers(0, len(good) - 1))]
        elif kind == "bit flips":
            flipped = bytearray(good)
            for _ in range(int(rng.integers(1, 8))):
                flipped[int(rng.integers(len(flipped)))] ^= 1 << int(rng.integers(8))
            payload = bytes(flipped)
        elif kind == "wrong encoding":
            payload, encoding = good, rng.choice(["application/json", "text/plain", "application/cdr;std_msgs/msg/Bool", ""])
        elif kind == "100 kB frame_id" and msgtype != protocol.BOOL:
            payload = encode(message(msgtype, frame_id="x" * 100_000))
        elif kind == "non-finite" and msgtype != protocol.BOOL:
            payload = encode(message(msgtype, value=float(rng.choice([math.nan, math.inf, -math.inf]))))
        elif kind == "absurd" and msgtype != protocol.BOOL:
            size = (int(rng.integers(1, 5000)), int(rng.integers(1, 5000)))
            huge = [1e308, -1e308, 5e-324, 1e30] if msgtype == protocol.TWIST_STAMPED else [3.4e38, -3.4e38, 1e-45, 1e30]  # float64, float32
            payload = encode(message(msgtype, value=float(rng.choice(huge)), size=size))
        elif kind == "wrong type":
            payload, encoding = protocol.encode(protocol.Number(1.0))[0], protocol.encoding_for(other)
        else:  # good, or a kind that has no numbers or strings to abuse (Bool): a well-formed sample
            payload = good
        attachment = None if kind == "no attachment" else protocol.pack_meta(first_seq + i, protocol.now_ns())
        yield kind, payload, str(encoding), attachment
