"""``dqnbot view``: one robot's namespace, live in Foxglove.

Listens to the robot's camera, scan, odometry and commands and to the runtime's decisions, and
serves them over Foxglove's WebSocket protocol with ``foxglove-sdk``:

| Foxglove topic | schema | from |
|---|---|---|
| ``/camera/image_raw`` | foxglove.RawImage, rgb8 | the camera, as sent (50x30) |
| ``/policy/view`` | foxglove.RawImage, mono8 | what the policy sees: gray, scaled up ``VIEW_SCALE`` times |
| ``/scan`` | foxglove.LaserScan | the range sensors, in ``base_link`` |
| ``/tf`` | foxglove.FrameTransform | ``odom`` -> ``base_link``, from odometry |
| ``/scene`` | foxglove.SceneUpdate | the path driven, the robot and, for a simulator, the track |
| ``/cmd_vel`` | JSON | the commanded twist |
| ``/policy/decision`` | JSON | the Q-values, the action, the frame's number and the latency |

Zenoh callbacks only queue samples; the view's loop decodes them and logs to Foxglove, so a
slow viewer never holds up zenoh's threads, and the runtime's loop is not touched at all.
"""

from __future__ import annotations

import math
import time
from collections import deque

import numpy as np

from agent.preprocess import to_gray
from robot_bridge import protocol
from robot_bridge.errors import UserError
from robot_bridge.node import Node, decode_incoming
from robot_bridge.protocol import Keys

VIEW_SCALE = 8  # /policy/view's pixels per camera pixel
PATH_POINTS = 2000  # odometry poses kept for the path (at 5 Hz, almost 7 minutes)
TOPICS = ("camera", "scan", "odom", "cmd_vel", "decision")

DECISION_SCHEMA = {
    "type": "object",
    "properties": {
        "q_values": {"type": "array", "items": {"type": "number"}, "description": "one per action"},
        "action": {"type": "integer", "description": "the action taken: the largest Q-value's"},
        "frame_seq": {"type": "integer", "description": "the camera sample's sequence number"},
        "latency_ms": {"type": "number", "description": "frame arrival to command published"},
    },
}
TWIST_SCHEMA = {"type": "object", "properties": {"linear": {"type": "number", "description": "m/s"}, "angular": {"type": "number", "description": "rad/s"}}}


def _time(stamp_ns: int):
    from foxglove.messages import Timestamp

    return Timestamp(int(stamp_ns // 1_000_000_000), int(stamp_ns % 1_000_000_000))


def _heading_quaternion(heading: float):
    from foxglove.messages import Quaternion

    return Quaternion(x=0.0, y=0.0, z=math.sin(heading / 2), w=math.cos(heading / 2))


def track_lines(track) -> list:
    """The track's walls (gray) and centre line (white) as Foxglove line loops in ``odom``."""
    from foxglove.messages import Color, LinePrimitive, LinePrimitiveLineType, Point3

    def loop(points, color, thickness):
        return LinePrimitive(type=LinePrimitiveLineType.LineLoop, thickness=thickness, color=color,
                             points=[Point3(x=float(x), y=float(y), z=0.0) for x, y in points])  # fmt: skip

    lines = [loop(wall, Color(r=0.5, g=0.5, b=0.5, a=1.0), 0.02) for wall in track.walls]
    return lines + [loop(track.centerline[::4], Color(r=1.0, g=1.0, b=1.0, a=0.6), 0.01)]


def layout():
    """The Foxglove layout of docs/foxglove-layout.json: what the policy sees and the camera; the
    3D scene (track, path, robot and scan); the Q-values, the action, the latency and the twist."""
    import foxglove.layouts as fl

    from robot_bridge.actions import ACTION_NAMES

    def image(title: str, topic: str):
        return fl.SplitItem(content=fl.ImagePanel(title=title, config=fl.ImageConfig(image_mode=fl.ImageModeConfig(image_topic=topic))))

    def plot(title: str, series: list[tuple[str, str]]):
        paths = [fl.PlotSeries(value=value, label=label, timestamp_method="receiveTime") for value, label in series]
        return fl.SplitItem(content=fl.PlotPanel(title=title, config=fl.PlotConfig(paths=paths)))

    shown = fl.BaseRendererBaseSettings(visible=True)
    scene = fl.ThreeDeePanel(
        title="track, path, robot and range scan",
        config=fl.ThreeDeeConfig(follow_tf="odom", topics={"/scene": fl.BaseRendererSceneUpdateTopicSettings(visible=True),
                                                           "/scan": fl.BaseRendererLaserScanTopicSettings(visible=True), "/tf": shown}),
    )  # fmt: skip
    return fl.Layout(
        content=fl.SplitContainer(direction="row", items=[
            fl.SplitItem(proportion=1, content=fl.SplitContainer(direction="column", items=[
                image("what the policy sees", "/policy/view"), image("camera", "/camera/image_raw")])),
            fl.SplitItem(proportion=2, content=scene),
            fl.SplitItem(proportion=1, content=fl.SplitContainer(direction="column", items=[
                plot("Q-values", [(f"/policy/decision.q_values[{i}]", name) for i, name in enumerate(ACTION_NAMES)]),
                plot("action and latency (ms)", [("/policy/decision.action", "action"), ("/policy/decision.latency_ms", "latency")]),
                plot("commanded twist", [("/cmd_vel.linear", "linear (m/s)"), ("/cmd_vel.angular", "angular (rad/s)")]),
            ])),
        ]),
    )  # fmt: skip


class LiveView(Node):
    """A Foxglove WebSocket server fed from a robot's namespace; call ``step`` in a loop."""

    def __init__(self, session, keys: Keys, host: str = "127.0.0.1", port: int = 8765, track=None):
        import foxglove
        from foxglove.channels import FrameTransformChannel, LaserScanChannel, RawImageChannel, SceneUpdateChannel

        super().__init__(session, keys)
        self.track_lines = track_lines(track) if track is not None else None  # static: built once, sent with every scene
        try:
            self.server = foxglove.start_server(name=f"dqnbot {keys.namespace}", host=host, port=port)
        except RuntimeError as error:  # the port taken, an address not on this machine
            raise UserError(f"cannot serve Foxglove on {host}:{port} ({error}): choose another --port or --host") from None
        self.camera = RawImageChannel("/camera/image_raw")
        self.policy_view = RawImageChannel("/policy/view")
        self.scan = LaserScanChannel("/scan")
        self.tf = FrameTransformChannel("/tf")
        self.scene = SceneUpdateChannel("/scene")
        self.cmd_vel = foxglove.Channel("/cmd_vel", schema=TWIST_SCHEMA)
        self.decision = foxglove.Channel("/policy/decision", schema=DECISION_SCHEMA)
        self.subscribe(*TOPICS)
        self.path: deque[tuple[float, float]] = deque(maxlen=PATH_POINTS)
        self.pose: protocol.Odometry | None = None
        self.forwarded = 0
        self._scene_at = -math.inf

    @property
    def port(self) -> int:
        return self.server.port

    def step(self, timeout: float = 0.05) -> int:
        """Forward what has arrived (waiting up to ``timeout`` for the first sample); returns how many."""
        forwarded = 0
        item = self.inbox.get(timeout)
        while item is not None:
            forwarded += self.handle(item)
            item = self.inbox.get(0.0)
        if time.monotonic() - self._scene_at >= 0.2:  # the scene at 5 Hz: new clients get the track within one period
            self.publish_scene()
        self.forwarded += forwarded
        return forwarded

    def handle(self, item) -> int:
        decoded = decode_incoming(item, protocol.TOPIC_TYPES[item.topic], self.counters)
        if decoded is None:
            return 0
        message, meta = decoded
        stamp = _time(meta.stamp_ns)
        if item.topic == "camera":
            self.publish_images(message.image, stamp)
        elif item.topic == "scan":
            self.publish_scan(message, stamp)
        elif item.topic == "odom":
            self.pose = message
            self.path.append((message.x, message.y))
            self.publish_transform(message, stamp)
        elif item.topic == "cmd_vel":
            self.cmd_vel.log({"linear": message.linear, "angular": message.angular}, log_time=meta.stamp_ns)
        elif item.topic == "decision":
            self.decision.log({"q_values": message.q_values.tolist(), "action": message.action, "frame_seq": message.frame_seq,
                               "latency_ms": message.latency_ms}, log_time=meta.stamp_ns)  # fmt: skip
        return 1

    def publish_images(self, rgb: np.ndarray, stamp) -> None:
        from foxglove.messages import RawImage

        h, w = rgb.shape[:2]
        self.camera.log(RawImage(timestamp=stamp, frame_id="camera", width=w, height=h, encoding="rgb8", step=3 * w, data=rgb.tobytes()))
        gray = np.repeat(np.repeat(to_gray(rgb), VIEW_SCALE, axis=0), VIEW_SCALE, axis=1)
        self.policy_view.log(RawImage(timestamp=stamp, frame_id="camera", width=w * VIEW_SCALE, height=h * VIEW_SCALE, encoding="mono8",
                                      step=w * VIEW_SCALE, data=gray.tobytes()))  # fmt: skip

    def publish_scan(self, scan: protocol.Scan, stamp) -> None:
        from foxglove.messages import LaserScan

        n = len(scan.ranges_m)
        ranges = np.where(np.isfinite(scan.ranges_m), scan.ranges_m, 0.0)  # Foxglove draws no point for 0, and cannot take inf
        self.scan.log(LaserScan(timestamp=stamp, frame_id="base_link", start_angle=0.0, end_angle=2 * math.pi * (n - 1) / n, ranges=ranges.tolist()))

    def publish_transform(self, odom: protocol.Odometry, stamp) -> None:
        from foxglove.messages import FrameTransform, Vector3

        self.tf.log(FrameTransform(timestamp=stamp, parent_frame_id="odom", child_frame_id="base_link",
                                   translation=Vector3(x=odom.x, y=odom.y, z=0.0), rotation=_heading_quaternion(odom.heading)))  # fmt: skip

    def publish_scene(self) -> None:
        from foxglove.messages import Color, CylinderPrimitive, LinePrimitive, Point3, Pose, SceneEntity, SceneUpdate, Vector3

        self._scene_at = time.monotonic()
        entities = []
        if self.track_lines is not None:
            entities.append(SceneEntity(frame_id="odom", id="track", lines=self.track_lines))
        if len(self.path) >= 2:
            path = LinePrimitive(thickness=0.015, color=Color(r=1.0, g=0.4, b=0.1, a=1.0), points=[Point3(x=x, y=y, z=0.01) for x, y in self.path])
            entities.append(SceneEntity(frame_id="odom", id="path", lines=[path]))
        if self.pose is not None:
            body = CylinderPrimitive(pose=Pose(position=Vector3(x=self.pose.x, y=self.pose.y, z=0.06), orientation=_heading_quaternion(self.pose.heading)),
                                     size=Vector3(x=0.16, y=0.16, z=0.12), color=Color(r=0.2, g=0.4, b=1.0, a=0.8))  # fmt: skip
            entities.append(SceneEntity(frame_id="odom", id="robot", cylinders=[body]))
        if entities:
            self.scene.log(SceneUpdate(entities=entities))

    def close(self) -> None:
        super().close()
        self.server.stop()
