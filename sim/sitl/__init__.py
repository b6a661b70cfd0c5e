"""Software in the loop: the robot bridge's own drivers driving a simulated robot.

``open_sitl`` builds the world and hands the bridge its hardware through the drivers' lowest
layers only (gpiozero's mock pins, an I2C bus, a video source), as PX4 and ArduPilot run their
unchanged flight stack against a simulator: nothing in ``robot_bridge`` knows it runs here.
"""

from __future__ import annotations

from robot_bridge.config import RobotConfig
from sim.sitl.config import SitlConfig, SitlWorld, load_world
from sim.sitl.world import SimulatedRobot


def open_sitl(config: RobotConfig, world: SitlWorld) -> SimulatedRobot:
    """The simulated robot, running, with its ``hardware``: the bridge's drivers on its mock pins,
    its I2C bus and its camera. Close the hardware, then the robot."""
    from gpiozero.pins.mock import MockFactory, MockPWMPin

    from robot_bridge.bridge import open_hardware

    factory = MockFactory(pin_class=MockPWMPin)
    robot = SimulatedRobot(world, config, factory)
    robot.hardware = open_hardware(config, pin_factory=factory, i2c_bus=robot.i2c_bus, video=robot.video)
    robot.start()
    return robot


__all__ = ["SimulatedRobot", "SitlConfig", "SitlWorld", "load_world", "open_sitl"]
