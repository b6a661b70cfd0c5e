"""The wire protocol: every message round-trips; anything malformed raises ProtocolError."""

import numpy as np
import pytest

from robot_bridge import protocol
from robot_bridge.protocol import CameraFrame, Command, Flag, Freshness, Keys, Meta, Number, Odometry, ProtocolError, Scan

MESSAGES = [
    (CameraFrame(np.random.default_rng(0).integers(0, 256, (30, 50, 3), dtype=np.uint8), 1_700_000_000_123_456_789), protocol.IMAGE),
    (Scan(np.array([0.1, np.inf, 0.3, 0.4, 0.5, 0.6, 0.2, 0.7], np.float32), stamp_ns=5), protocol.LASER_SCAN),
    (Flag(True), protocol.BOOL),
    (Number(-0.0125), protocol.FLOAT64),
    (Odometry(1.25, 2.5, -2.0, 0.25, 1.152, 7), protocol.ODOMETRY),
    (Command(0.35, -1.152, 9), protocol.TWIST_STAMPED),
]


@pytest.mark.parametrize("message, msgtype", MESSAGES)
def test_round_trip(message, msgtype):
    payload, encoding = protocol.encode(message)
    assert encoding == f"application/cdr;{msgtype}"
    back = protocol.decode(payload, encoding, msgtype)
    assert type(back) is type(message)
    for key, value in vars(message).items():
        if isinstance(value, np.ndarray):
            assert np.array_equal(getattr(back, key), value)
        elif isinstance(value, float):
            assert getattr(back, key) == pytest.approx(value, abs=1e-6)
        else:
            assert getattr(back, key) == value


def test_scan_carries_metres_and_paper_values():
    payload, encoding = protocol.encode(Scan(np.array([0.005, 0.355, 0.7, np.inf], np.float32)))
    scan = protocol.decode(payload, encoding, protocol.LASER_SCAN)
    assert scan.paper_values.tolist() == pytest.approx([1000.0, 500.0, 0.0, 0.0], abs=0.1)


@pytest.mark.parametrize(
    "payload, encoding, expected",
    [
        (b"", "application/cdr;sensor_msgs/msg/Image", protocol.IMAGE),
        (b"\x00\x01\x00\x00garbage", "application/cdr;sensor_msgs/msg/Image", protocol.IMAGE),
        (protocol.encode(Flag(True))[0], "application/cdr;sensor_msgs/msg/Image", protocol.IMAGE),
        (protocol.encode(Command(0.1, 0.2))[0], "application/json", protocol.TWIST_STAMPED),
        (protocol.encode(Command(0.1, 0.2))[0][:20], "application/cdr;geometry_msgs/msg/TwistStamped", protocol.TWIST_STAMPED),
        (protocol.encode(Command(float("nan"), 0.2))[0], "application/cdr;geometry_msgs/msg/TwistStamped", protocol.TWIST_STAMPED),
    ],
)
def test_malformed_samples_raise_protocol_error(payload, encoding, expected):
    with pytest.raises(ProtocolError):
        protocol.decode(payload, encoding, expected)


def test_image_whose_size_does_not_match_its_data_is_refused():
    frame = CameraFrame(np.zeros((30, 50, 3), np.uint8))
    ros, _ = protocol.to_ros(frame)
    ros.width = 51
    payload = bytes(protocol.typestore().serialize_cdr(ros, protocol.IMAGE))
    with pytest.raises(ProtocolError, match="does not fit"):
        protocol.decode(payload, protocol.encoding_for(protocol.IMAGE), protocol.IMAGE)
    ros.width, ros.encoding = 50, "bgr8"
    payload = bytes(protocol.typestore().serialize_cdr(ros, protocol.IMAGE))
    with pytest.raises(ProtocolError, match="rgb8"):
        protocol.decode(payload, protocol.encoding_for(protocol.IMAGE), protocol.IMAGE)


def test_attachment_and_freshness():
    assert protocol.unpack_meta(protocol.pack_meta(42, 123)) == Meta(42, 123)
    for bad in (None, b"", b"x" * 20, protocol.pack_meta(1, 2)[:-1]):
        with pytest.raises(ProtocolError):
            protocol.unpack_meta(bad)
    fresh = Freshness(max_age_s=0.5)
    now = 10_000_000_000
    assert fresh.accept(Meta(1, now), now)
    assert not fresh.accept(Meta(1, now), now)  # duplicate
    assert not fresh.accept(Meta(0, now), now)  # out of order
    assert not fresh.accept(Meta(2, now - 600_000_000), now)  # stale by stamp
    assert fresh.accept(Meta(3, now - 100_000_000), now)
    assert (fresh.out_of_order, fresh.stale) == (2, 1)


def test_keys_follow_ros_topic_names():
    keys = Keys("lab/robot1")
    assert (keys.camera, keys.scan, keys.cmd_vel, keys.reset) == ("lab/robot1/camera/image_raw", "lab/robot1/scan", "lab/robot1/cmd_vel", "lab/robot1/sim/reset")
    for bad in ("", "/dqnbot", "dqnbot/", "robots/*"):
        with pytest.raises(ProtocolError):
            Keys(bad)
