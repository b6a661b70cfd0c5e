"""``dqnbot estop``: latch a robot's stop from any machine on its network, or release it.

The stop is the robot's own (its bridge's, or a simulator's, command gate): it holds until a
release. Any well-formed Bool true on ``<ns>/estop`` latches it, so a plain ``z_put`` of
``true`` or a ROS 2 ``std_msgs/Bool`` stops the robot as well as this command does; a release is
taken only as a CDR Bool false with its encoding and a dqnbot attachment, which this command sends.
"""

from __future__ import annotations

import time

from robot_bridge import protocol
from robot_bridge.protocol import Keys


def send_estop(session, keys: Keys, engage: bool, wait_s: float = 3.0) -> bool:
    """Publish a stop (or a release) on ``keys.estop``; whether a node subscribed to it (a bridge or
    a simulator) was reached. It is published even when none was seen within ``wait_s``."""
    import zenoh

    publisher = session.declare_publisher(keys.estop, encoding=zenoh.Encoding(protocol.encoding_for(protocol.BOOL)),
                                          congestion_control=zenoh.CongestionControl.BLOCK, express=True)  # fmt: skip
    try:
        deadline = time.monotonic() + wait_s
        while not publisher.matching_status.matching and time.monotonic() < deadline:
            time.sleep(0.01)
        reached = publisher.matching_status.matching
        payload, _ = protocol.encode(protocol.Flag(engage))
        publisher.put(payload, attachment=protocol.Sequencer().next().attachment())
        return reached
    finally:
        publisher.undeclare()
