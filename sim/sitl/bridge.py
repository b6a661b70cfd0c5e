"""``dqnbot bridge --sitl``: the bridge on a simulated robot, with the ground truth beside it."""

from __future__ import annotations

import threading

from robot_bridge.bridge import Bridge
from robot_bridge.config import RobotConfig
from robot_bridge.protocol import Keys
from sim.sitl import open_sitl
from sim.sitl.config import SitlWorld
from sim.sitl.truth import GroundTruth


class SitlBridge:
    """The unchanged ``Bridge`` on the hardware of a ``SimulatedRobot``, and a ``GroundTruth``
    node on the same session; ``close()`` (or leaving a ``with`` block) stops all of it."""

    def __init__(self, session, keys: Keys, config: RobotConfig, world: SitlWorld, status_every_s: float = 5.0):
        self.robot = open_sitl(config, world)
        try:
            self.bridge = Bridge(session, keys, config, self.robot.hardware, status_every_s=status_every_s)
            self.truth = GroundTruth(session, keys, self.robot)
        except BaseException:
            self._close_robot()
            raise

    def run(self, max_steps: int | None = None, should_stop=lambda: False) -> None:
        """The bridge's loop in this thread, the ground truth's in another, until either stops."""
        done = threading.Event()
        truth = threading.Thread(target=self.truth.run, kwargs={"should_stop": lambda: done.is_set() or should_stop()}, name="sitl-truth")
        truth.start()
        try:
            self.bridge.run(max_steps=max_steps, should_stop=should_stop)
        finally:
            done.set()
            truth.join()

    def _close_robot(self) -> None:
        self.robot.hardware.close()
        self.robot.close()

    def close(self) -> None:
        self.truth.close()
        self.bridge.close()
        self._close_robot()

    def __enter__(self):
        return self

    def __exit__(self, *_) -> None:
        self.close()
