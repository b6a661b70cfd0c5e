"""What only a simulator knows, on the wire beside the bridge, so that ``dqnbot score`` can score
a SITL robot: for each scan the bridge publishes, the robot's true pose and velocity (odom) and
the metres it gained along the road since the scan before (progress), under the scan's
sequence number."""

from __future__ import annotations

from robot_bridge import protocol
from robot_bridge.node import Node
from robot_bridge.protocol import Keys
from sim.sitl.world import SimulatedRobot


class GroundTruth(Node):
    def __init__(self, session, keys: Keys, robot: SimulatedRobot):
        super().__init__(session, keys)
        self.robot = robot
        self.out = self.publishers("odom", "progress")
        self.subscribe("scan")
        self._reported_m = robot.truth()[2]

    def run(self, should_stop=lambda: False) -> None:
        while not should_stop():
            item = self.inbox.get(timeout=0.1)
            if item is None:
                continue
            try:
                meta = protocol.unpack_meta(item.attachment)
            except protocol.ProtocolError:
                continue
            (x, y, heading), (linear, angular), travelled = self.robot.truth()
            odom = protocol.Odometry(float(x), float(y), float(heading), linear, angular, meta.stamp_ns)
            self.out.put({"odom": odom, "progress": protocol.Number(travelled - self._reported_m)}, meta)
            self._reported_m = travelled
