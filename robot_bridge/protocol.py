"""The wire protocol shared by the simulator, the robot bridge and the runtime.

Keys are ROS topic names without the leading slash, under a namespace, so zenoh-bridge-ros2dds
shows them to ROS 2 as topics. Payloads are CDR-encoded standard ROS 2 messages (rosbags'
typestore), sent with zenoh encoding ``application/cdr`` and the type name as schema. Every
sample carries an attachment with the publisher's sequence number and stamp, so receivers
drop stale and out-of-order samples. Nothing outside this module touches CDR: decoding gives
small typed objects, and anything that does not decode raises :class:`ProtocolError`.
"""

from __future__ import annotations

import math
import struct
import time
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from robot_bridge.ranges import paper_value

DEFAULT_NAMESPACE = "dqnbot"

IMAGE = "sensor_msgs/msg/Image"
LASER_SCAN = "sensor_msgs/msg/LaserScan"
BOOL = "std_msgs/msg/Bool"
FLOAT64 = "std_msgs/msg/Float64"
ODOMETRY = "nav_msgs/msg/Odometry"
TWIST_STAMPED = "geometry_msgs/msg/TwistStamped"
DECISION = "dqnbot_msgs/msg/Decision"

# The policy's decision has no standard ROS 2 message; this one is registered with the typestore,
# so it travels as CDR like the others and a recording carries its definition for Foxglove.
DECISION_MSG = """\
# One decision of the runtime: what the policy thought of the frame numbered frame_seq.
std_msgs/Header header        # stamp: when the command went out; frame_id: base_link
uint64 frame_seq              # the camera sample's sequence number (its attachment's)
float32[] q_values            # one per action, in the model's action order
uint8 action                  # the action taken: the index of the largest Q-value
float32 latency_ms            # from the frame's arrival to the command's publication
"""


class ProtocolError(ValueError):
    """A sample that is not what its key promises: wrong type, size, encoding or garbage."""


@dataclass(frozen=True)
class Keys:
    """Every key of one robot's namespace."""

    namespace: str = DEFAULT_NAMESPACE

    def __post_init__(self) -> None:
        ns = self.namespace
        if not ns or ns.startswith("/") or ns.endswith("/") or any(c in ns for c in "*$?#"):
            raise ProtocolError(f"namespace {ns!r} must be a plain key like 'dqnbot' or 'lab/robot1'")

    @property
    def camera(self) -> str:
        return f"{self.namespace}/camera/image_raw"

    @property
    def scan(self) -> str:
        return f"{self.namespace}/scan"

    @property
    def collision(self) -> str:
        return f"{self.namespace}/collision"

    @property
    def odom(self) -> str:
        return f"{self.namespace}/odom"

    @property
    def cmd_vel(self) -> str:
        return f"{self.namespace}/cmd_vel"

    @property
    def estop(self) -> str:
        return f"{self.namespace}/estop"

    @property
    def reset(self) -> str:
        return f"{self.namespace}/sim/reset"

    @property
    def decision(self) -> str:
        """Runtime only: each decision's Q-values, action and latency."""
        return f"{self.namespace}/policy/decision"

    @property
    def progress(self) -> str:
        """Simulator only: metres along the centre line since the episode began (ground truth)."""
        return f"{self.namespace}/sim/progress"

    def alive(self, node: str) -> str:
        return f"{self.namespace}/alive/{node}"

    @property
    def all(self) -> str:
        return f"{self.namespace}/**"


TOPIC_TYPES = {
    "camera": IMAGE, "scan": LASER_SCAN, "collision": BOOL, "odom": ODOMETRY, "cmd_vel": TWIST_STAMPED, "estop": BOOL, "progress": FLOAT64,
    "decision": DECISION,
}  # fmt: skip


@lru_cache(maxsize=1)
def typestore():
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    store.register(get_types_from_msg(DECISION_MSG, DECISION))
    return store


def encoding_for(msgtype: str) -> str:
    return f"application/cdr;{msgtype}"


# --- attachment: sequence number and stamp -----------------------------------------------

_ATTACHMENT = struct.Struct("<4sQq")
_MAGIC = b"DQB1"


@dataclass(frozen=True)
class Meta:
    seq: int
    stamp_ns: int

    def attachment(self) -> bytes:
        return pack_meta(self.seq, self.stamp_ns)


def pack_meta(seq: int, stamp_ns: int) -> bytes:
    return _ATTACHMENT.pack(_MAGIC, seq, stamp_ns)


def unpack_meta(attachment: bytes | None) -> Meta:
    if attachment is None or len(attachment) != _ATTACHMENT.size:
        raise ProtocolError("missing or malformed attachment (sequence number and stamp)")
    magic, seq, stamp = _ATTACHMENT.unpack(attachment)
    if magic != _MAGIC:
        raise ProtocolError("attachment is not a dqnbot attachment")
    return Meta(seq, stamp)


def now_ns() -> int:
    return time.time_ns()


# --- typed messages ----------------------------------------------------------------------


@dataclass
class CameraFrame:
    image: np.ndarray  # (H, W, 3) uint8 RGB
    stamp_ns: int = 0
    frame_id: str = "camera"

    @staticmethod
    def sample_bytes(image_shape: tuple[int, int, int]) -> int:
        """The size on the wire of one frame of ``image_shape``."""
        return len(encode(CameraFrame(np.zeros(image_shape, np.uint8)))[0])


@dataclass
class Scan:
    ranges_m: np.ndarray  # (count,) float32; +inf where nothing is in range, NaN where the sensor failed (REP 117)
    range_min: float = 0.01
    range_max: float = 0.70
    stamp_ns: int = 0
    frame_id: str = "base_link"

    @property
    def paper_values(self) -> np.ndarray:
        return paper_value(self.ranges_m, self.range_min, self.range_max)


@dataclass
class Flag:
    value: bool


@dataclass
class Number:
    value: float


@dataclass
class Odometry:
    x: float
    y: float
    heading: float
    linear: float = 0.0
    angular: float = 0.0
    stamp_ns: int = 0


@dataclass
class Command:
    linear: float  # m/s, forward positive
    angular: float  # rad/s, counter-clockwise positive
    stamp_ns: int = 0


@dataclass
class Decision:
    q_values: np.ndarray  # (actions,) float32
    action: int
    frame_seq: int
    latency_ms: float
    stamp_ns: int = 0


def _stamp(ns: int):
    ts = typestore().types
    return ts["builtin_interfaces/msg/Time"](sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000))


def _header(ns: int, frame_id: str):
    return typestore().types["std_msgs/msg/Header"](stamp=_stamp(ns), frame_id=frame_id)


def _ns(header) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def _vector3(x=0.0, y=0.0, z=0.0):
    return typestore().types["geometry_msgs/msg/Vector3"](x=float(x), y=float(y), z=float(z))


def to_ros(message: object):
    """(ROS message, type name) for a typed message."""
    t = typestore().types
    if isinstance(message, CameraFrame):
        image = np.ascontiguousarray(message.image, dtype=np.uint8)
        h, w = image.shape[:2]
        ros = t[IMAGE](header=_header(message.stamp_ns, message.frame_id), height=h, width=w, encoding="rgb8", is_bigendian=0, step=3 * w, data=image.reshape(-1))
        return ros, IMAGE
    if isinstance(message, Scan):
        n = len(message.ranges_m)
        increment = 2 * math.pi / n
        ros = t[LASER_SCAN](
            header=_header(message.stamp_ns, message.frame_id), angle_min=0.0, angle_max=increment * (n - 1), angle_increment=increment,
            time_increment=0.0, scan_time=0.0, range_min=float(message.range_min), range_max=float(message.range_max),
            ranges=np.asarray(message.ranges_m, dtype=np.float32), intensities=np.zeros(0, np.float32),
        )  # fmt: skip
        return ros, LASER_SCAN
    if isinstance(message, Flag):
        return t[BOOL](data=bool(message.value)), BOOL
    if isinstance(message, Number):
        return t[FLOAT64](data=float(message.value)), FLOAT64
    if isinstance(message, Odometry):
        pose = t["geometry_msgs/msg/Pose"](
            position=t["geometry_msgs/msg/Point"](x=float(message.x), y=float(message.y), z=0.0),
            orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(message.heading / 2), w=math.cos(message.heading / 2)),
        )
        twist = t["geometry_msgs/msg/Twist"](linear=_vector3(message.linear), angular=_vector3(z=message.angular))
        ros = t[ODOMETRY](
            header=_header(message.stamp_ns, "odom"), child_frame_id="base_link",
            pose=t["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
            twist=t["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=np.zeros(36)),
        )  # fmt: skip
        return ros, ODOMETRY
    if isinstance(message, Command):
        twist = t["geometry_msgs/msg/Twist"](linear=_vector3(message.linear), angular=_vector3(z=message.angular))
        return t[TWIST_STAMPED](header=_header(message.stamp_ns, "base_link"), twist=twist), TWIST_STAMPED
    if isinstance(message, Decision):
        ros = t[DECISION](
            header=_header(message.stamp_ns, "base_link"), frame_seq=int(message.frame_seq), q_values=np.asarray(message.q_values, np.float32),
            action=int(message.action), latency_ms=float(message.latency_ms),
        )  # fmt: skip
        return ros, DECISION
    raise TypeError(f"no wire form for {type(message).__name__}")


def encode(message: object) -> tuple[bytes, str]:
    """(CDR bytes, zenoh encoding string) of a typed message."""
    ros, msgtype = to_ros(message)
    return bytes(typestore().serialize_cdr(ros, msgtype)), encoding_for(msgtype)


def from_ros(ros, msgtype: str) -> object:
    if msgtype == IMAGE:
        if ros.encoding != "rgb8":
            raise ProtocolError(f"camera image encoding {ros.encoding!r}, expected 'rgb8'")
        if ros.step != 3 * ros.width or len(ros.data) != ros.height * ros.step or ros.height == 0 or ros.width == 0:
            raise ProtocolError(f"camera image of {len(ros.data)} bytes does not fit {ros.width}x{ros.height} rgb8")
        return CameraFrame(np.asarray(ros.data, dtype=np.uint8).reshape(ros.height, ros.width, 3), _ns(ros.header), ros.header.frame_id)
    if msgtype == LASER_SCAN:
        ranges = np.asarray(ros.ranges, dtype=np.float32)
        if len(ranges) == 0 or (ranges < 0).any():  # NaN is allowed: an invalid measurement (REP 117)
            raise ProtocolError("scan with no ranges or negative ranges")
        return Scan(ranges, float(ros.range_min), float(ros.range_max), _ns(ros.header), ros.header.frame_id)
    if msgtype == BOOL:
        return Flag(bool(ros.data))
    if msgtype == FLOAT64:
        return Number(float(ros.data))
    if msgtype == ODOMETRY:
        q = ros.pose.pose.orientation
        heading = 2 * math.atan2(q.z, q.w)
        p = ros.pose.pose.position
        return Odometry(p.x, p.y, heading, ros.twist.twist.linear.x, ros.twist.twist.angular.z, _ns(ros.header))
    if msgtype == TWIST_STAMPED:
        linear, angular = ros.twist.linear.x, ros.twist.angular.z
        if not (math.isfinite(linear) and math.isfinite(angular)):
            raise ProtocolError("command with a non-finite velocity")
        return Command(linear, angular, _ns(ros.header))
    if msgtype == DECISION:
        q_values = np.asarray(ros.q_values, np.float32)
        if len(q_values) == 0 or not np.isfinite(q_values).all() or ros.action >= len(q_values):
            raise ProtocolError("decision with no Q-values, a non-finite one, or an action without a Q-value")
        return Decision(q_values, int(ros.action), int(ros.frame_seq), float(ros.latency_ms), _ns(ros.header))
    raise ProtocolError(f"unexpected message type {msgtype}")


STOP_TEXTS = (b"true", b"1")  # what zenoh's z_put, or any tool that sends text, may put on the e-stop's key


def asks_to_stop(payload: bytes) -> bool:
    """Whether an e-stop sample's payload is a Bool ``true`` in any well-formed shape: the text
    ``true`` or ``1`` (any case, spaces around), or a CDR ``std_msgs/Bool`` whose value is 1,
    whatever the sample's encoding and attachment say (a ROS 2 node's, through
    zenoh-bridge-ros2dds or rmw_zenoh, carries no dqnbot attachment)."""
    payload = bytes(payload)
    if payload.strip().lower() in STOP_TEXTS:
        return True
    if not 5 <= len(payload) <= 8 or payload[4] != 1 or any(payload[5:]):  # header, the value, at most CDR's padding
        return False
    try:
        return bool(typestore().deserialize_cdr(payload, BOOL).data)
    except Exception:  # rosbags raises assorted errors on garbage
        return False


def decode(payload: bytes, encoding: str, expected: str) -> object:
    """Decode a sample that should hold message type ``expected``; ProtocolError if it does not."""
    if encoding != encoding_for(expected):
        raise ProtocolError(f"encoding {encoding!r}, expected {encoding_for(expected)!r}")
    try:
        ros = typestore().deserialize_cdr(bytes(payload), expected)
    except Exception as error:  # rosbags raises assorted errors on garbage
        raise ProtocolError(f"payload is not a valid {expected} ({type(error).__name__})") from None
    return from_ros(ros, expected)


class Sequencer:
    """Numbers outgoing samples: one counter per publisher, stamps from the wall clock."""

    def __init__(self, start: int = 0):
        self.seq = start

    def next(self, stamp_ns: int | None = None) -> Meta:
        self.seq += 1
        return Meta(self.seq, now_ns() if stamp_ns is None else stamp_ns)


class Freshness:
    """Accepts a sample only if it is newer (by sequence number) than the last one accepted
    from the same stream and not older than ``max_age_s``; counts what it drops."""

    def __init__(self, max_age_s: float | None = None):
        self.max_age_ns = None if max_age_s is None else int(max_age_s * 1e9)
        self.last_seq: int | None = None
        self.out_of_order = 0
        self.stale = 0

    def accept(self, meta: Meta, now: int | None = None) -> bool:
        if self.last_seq is not None and meta.seq <= self.last_seq:
            self.out_of_order += 1
            return False
        if self.max_age_ns is not None and (now if now is not None else now_ns()) - meta.stamp_ns > self.max_age_ns:
            self.stale += 1
            return False
        self.last_seq = meta.seq
        return True

    def restart(self) -> None:
        """Forget the stream's position (the publisher restarted)."""
        self.last_seq = None
