"""The simulated robot under the bridge's own drivers: a pymunk world that runs in real time.

Its thread advances the world at ``physics_rate_hz`` from the wheel speeds the motor models
read off the drive train's mock pins. The bridge's drivers sense it through their lowest
layers only: the camera's ``read`` renders the pose of that moment at the capture resolution,
each VL53L0X on the I2C bus measures its beam, and the bumper's pin is pressed while the body
touches a wall. A robot that touched a wall stays there ``contact_hold_s``, then is put back
on the road, as the simulator's real-time mode does.
"""

from __future__ import annotations

import math
import threading
import time

import cv2
import numpy as np

from robot_bridge.config import RobotConfig
from robot_bridge.kinematics import wheels_to_twist
from robot_bridge.tomlconfig import ConfigError
from sim.core import Simulation
from sim.sensors import RangeSensors
from sim.sitl.config import SitlWorld, world_for_robot
from sim.sitl.i2c import SimulatedI2CBus, SimulatedVL53L0X
from sim.sitl.motors import SimulatedMotor

OUT_OF_RANGE_MM = 8190  # what a VL53L0X reports with nothing in range


class SimulatedVideo:
    """What ``cv2.VideoCapture`` gives the bridge's camera: BGR frames at the capture size.
    While ``stalled``, no frame comes (``read`` returns False, as a camera that dropped out)."""

    def __init__(self, robot: SimulatedRobot):
        self.robot = robot
        self.stalled = False

    def isOpened(self) -> bool:  # noqa: N802 (OpenCV's name)
        return True

    def set(self, prop: int, value: float) -> bool:
        return True  # the size is the world's: robot.toml's capture size

    def grab(self) -> bool:
        return not self.stalled

    def read(self):
        if self.stalled:
            return False, None
        return True, cv2.cvtColor(self.robot.capture(), cv2.COLOR_RGB2BGR)

    def release(self) -> None:
        pass


class SimulatedRobot:
    def __init__(self, world: SitlWorld, robot: RobotConfig, factory):
        self.robot_config, self.sitl = robot, world.sitl
        self.sim = Simulation(world_for_robot(world.sim, robot), 1)
        self.rng = np.random.default_rng(self.sitl.seed)
        self.lock = threading.Lock()  # the world's state, between its thread and the bridge's sensing
        self.factory = factory
        self.angles = np.radians(np.asarray(robot.ranges.angles_deg, np.float64))
        self.ranges_m = np.full(len(self.angles), np.inf)
        self._range_sensors, self._range_track = None, None  # the sensors of the road they were built for
        self.sim.restart(0, self.rng, seed=self.sitl.seed)
        self._sense_ranges()
        self.video = SimulatedVideo(self)
        if robot.ranges.kind == "hcsr04":
            raise ConfigError("ranges.kind: SITL simulates VL53L0X range sensors (or none), not HC-SR04")
        pins = robot.ranges.xshut_pins if robot.ranges.kind == "vl53l0x" else ()
        self.range_devices = [SimulatedVL53L0X(factory.pin(pin), self._distance_mm(i), self.sitl.ranging_time_s) for i, pin in enumerate(pins)]
        self.i2c_bus = SimulatedI2CBus(self.range_devices)
        motors, drive, sitl = robot.motors, robot.drive, self.sitl
        mirrored = (motors.invert_left if sitl.left_mirrored is None else sitl.left_mirrored,
                    motors.invert_right if sitl.right_mirrored is None else sitl.right_mirrored)  # fmt: skip
        self.motors = [
            SimulatedMotor(factory, motors.driver, pins, flip, drive.full_duty_speed_m_s, gain, bias, sitl.dead_band, sitl.motor_time_constant_s)
            for pins, flip, gain, bias in zip((motors.left_pins, motors.right_pins), mirrored, (sitl.left_gain, sitl.right_gain),
                                              (sitl.left_bias_m_s, sitl.right_bias_m_s))
        ]  # fmt: skip
        self.twist = (0.0, 0.0)  # the body's linear and angular velocity
        self.travelled_m = 0.0  # along the centre line, signed, over every episode
        self.collisions = 0
        self.touched_at: float | None = None
        self.physics_ticks = 0
        self.physics_overruns = 0
        self.hardware = None  # the bridge's drivers on this robot (open_sitl)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="sitl-world", daemon=True)

    # --- what the drivers sense ------------------------------------------------------------
    def _sense_ranges(self) -> None:
        if self._range_track is not self.sim.track:  # a new road (random roads): sensors for its map
            self._range_sensors = RangeSensors(self.sim.config.ranges, self.sim.config.robot, self.sim.track, angles_rad=self.angles)
            self._range_track = self.sim.track
        self.ranges_m = self._range_sensors.read(self.sim.poses())[0]

    def _distance_mm(self, i: int):
        def measure() -> int:
            metres = self.ranges_m[i]
            return OUT_OF_RANGE_MM if not math.isfinite(metres) else int(round(1000 * metres))

        return measure

    def capture(self) -> np.ndarray:
        """(capture H, capture W, 3) uint8 RGB from the pose of now."""
        with self.lock:
            return self.sim.cameras.captures(self.sim.poses(), np.array([0]))[0][0]

    def truth(self) -> tuple[np.ndarray, tuple[float, float], float]:
        """The pose (x, y, heading), the body's twist and the metres travelled along the road."""
        with self.lock:
            return self.sim.poses()[0].copy(), self.twist, self.travelled_m

    # --- the world's own loop ----------------------------------------------------------------
    def start(self) -> None:
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2)

    def _run(self) -> None:
        dt = 1.0 / self.sitl.physics_rate_hz
        next_tick = time.monotonic()
        while not self._stop.is_set():
            wait = next_tick - time.monotonic()
            if wait > 0:
                self._stop.wait(wait)
                continue
            self.tick(dt)
            next_tick += dt
            if time.monotonic() - next_tick > 0.1:  # fell far behind (a stalled machine): go on from now, not in a sprint
                next_tick = time.monotonic()
                self.physics_overruns += 1

    def tick(self, dt: float) -> None:
        """Advance the world by ``dt`` seconds."""
        left, right = (motor.step(dt) for motor in self.motors)
        conditions = self.sim.conditions[0]  # a randomised world's wheels, on top of the motors' own
        left = left * conditions.wheel_gain[0] + (conditions.wheel_bias_m_s[0] if left else 0.0)
        right = right * conditions.wheel_gain[1] + (conditions.wheel_bias_m_s[1] if right else 0.0)
        with self.lock:
            self.physics_ticks += 1
            if self.touched_at is not None:
                if time.monotonic() - self.touched_at < self.sitl.contact_hold_s:
                    return
                self._put_back()
            collided, gained = self.sim.roll(np.array([left]), np.array([right]), dt)
            self.travelled_m += float(gained[0])
            linear, angular = wheels_to_twist(left, right, self.sim.config.drive)
            self.twist = (float(linear), float(angular))
            self._sense_ranges()
            if collided[0]:
                self.collisions += 1
                self.touched_at = time.monotonic()
                self.twist = (0.0, 0.0)
                self._bumper(pressed=True)

    def _put_back(self) -> None:
        self.sim.restart(0, self.rng)
        for motor in self.motors:
            motor.stop()
        self.touched_at = None
        self._sense_ranges()
        self._bumper(pressed=False)

    def _bumper(self, pressed: bool) -> None:
        pin = self.robot_config.safety.bumper_pin
        if pin is not None:  # a switch to ground, read with the pull-up
            self.factory.pin(pin).drive_low() if pressed else self.factory.pin(pin).drive_high()
