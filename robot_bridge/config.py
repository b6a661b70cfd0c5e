"""``robot.toml``: the real robot's pins, buses, geometry, limits and sensors."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from robot_bridge.tomlconfig import check, check_positive

GPIO_PINS = range(0, 28)


def _pins(path: str, pins, count: int | None = None) -> None:
    if count is not None:
        check(len(pins) == count, path, f"needs {count} pins, got {len(pins)}")
    for pin in pins:
        check(pin in GPIO_PINS, path, f"GPIO {pin} is not a Raspberry Pi header GPIO (0-27)")


@dataclass(frozen=True)
class MotorConfig:
    """Two H-bridge channels: ``pwm-pair`` (DRV8833, L298N: forward and backward pins per
    motor) or ``phase-enable`` (DRV8835-style phase pin and PWM enable pin)."""

    driver: Literal["pwm-pair", "phase-enable"] = "pwm-pair"
    left_pins: tuple[int, int] = (12, 13)  # (forward, backward) or (phase, enable)
    right_pins: tuple[int, int] = (18, 19)
    pwm_frequency_hz: int = 1000
    invert_left: bool = False
    invert_right: bool = True  # mirrored mounting: the right motor turns the other way for forward

    def validate(self, path: str) -> None:
        _pins(f"{path}.left_pins", self.left_pins, 2)
        _pins(f"{path}.right_pins", self.right_pins, 2)
        check(len(set(self.left_pins + self.right_pins)) == 4, f"{path}.right_pins", "motor pins must all differ")
        check(50 <= self.pwm_frequency_hz <= 100_000, f"{path}.pwm_frequency_hz", f"must be in [50, 100000], got {self.pwm_frequency_hz}")


@dataclass(frozen=True)
class DriveConfig:
    """Geometry and limits: twist -> wheel speeds -> duty cycles."""

    wheel_base_m: float = 0.13
    wheel_radius_m: float = 0.025
    full_duty_speed_m_s: float = 0.5  # wheel surface speed at duty 1.0, measured on the robot
    max_linear_m_s: float = 0.4
    max_angular_rad_s: float = 2.5
    max_acceleration_m_s2: float = 3.0  # slew limit on each wheel
    left_gain: float = 1.0  # calibration: duty multipliers that make the robot drive straight
    right_gain: float = 1.0
    min_duty: float = 0.0  # duties below this (the motors' dead band) are raised to it

    def validate(self, path: str) -> None:
        check_positive(self, path, "wheel_base_m", "wheel_radius_m", "full_duty_speed_m_s", "max_linear_m_s", "max_angular_rad_s", "max_acceleration_m_s2", "left_gain", "right_gain")
        check(0 <= self.min_duty < 1, f"{path}.min_duty", f"must be in [0, 1), got {self.min_duty}")


@dataclass(frozen=True)
class RangeSensorsConfig:
    """Eight sensors at ``angles_deg`` (counter-clockwise from forward), as the scan's beams."""

    kind: Literal["vl53l0x", "hcsr04", "none"] = "vl53l0x"
    angles_deg: tuple[float, ...] = (0.0, 45.0, 90.0, 135.0, 180.0, 225.0, 270.0, 315.0)
    min_m: float = 0.01
    max_m: float = 0.70
    mount_radius_m: float = 0.08  # sensors sit on the body's edge: readings are from there
    i2c_bus: int = 1
    xshut_pins: tuple[int, ...] = (4, 5, 6, 16, 17, 22, 23, 24)  # VL53L0X: one per sensor
    first_address: int = 0x30  # VL53L0X: sensor i moves to first_address + i
    trigger_pins: tuple[int, ...] = ()  # HC-SR04
    echo_pins: tuple[int, ...] = ()

    def validate(self, path: str) -> None:
        n = len(self.angles_deg)
        check(n >= 1, f"{path}.angles_deg", "needs at least one sensor")
        check(self.max_m > self.min_m >= 0, f"{path}.max_m", "must exceed min_m")
        if self.kind == "vl53l0x":
            _pins(f"{path}.xshut_pins", self.xshut_pins, n)
            check(0x08 <= self.first_address and self.first_address + n <= 0x77, f"{path}.first_address", "addresses must stay in 0x08..0x77")
        if self.kind == "hcsr04":
            _pins(f"{path}.trigger_pins", self.trigger_pins, n)
            _pins(f"{path}.echo_pins", self.echo_pins, n)


@dataclass(frozen=True)
class CameraConfig:
    """``source``: a device index ("0"), a file or URL for OpenCV, or "picamera2".

    A Raspberry Pi camera runs its own auto exposure; ``auto_exposure = false`` locks it at
    ``exposure_time_us`` and ``analogue_gain`` instead, as the simulator's default locked
    exposure is (``[sim.exposure]`` models the auto one)."""

    source: str = "0"
    width: int = 50
    height: int = 30
    capture_width: int = 320
    capture_height: int = 240
    auto_exposure: bool = True
    exposure_time_us: int = 10_000
    analogue_gain: float = 1.0

    def validate(self, path: str) -> None:
        check(bool(self.source), f"{path}.source", "must not be empty")
        for name in ("width", "height", "capture_width", "capture_height", "exposure_time_us"):
            check(getattr(self, name) >= 1, f"{path}.{name}", "must be at least 1")
        check(self.analogue_gain >= 1.0, f"{path}.analogue_gain", f"must be at least 1 (the sensor's unity gain), got {self.analogue_gain}")
        check(self.auto_exposure or self.source == "picamera2", f"{path}.auto_exposure",
              f"false locks the exposure of source 'picamera2' only, not {self.source!r}; lock a USB camera's with "
              "v4l2-ctl (auto_exposure=1, exposure_time_absolute=...)")  # fmt: skip


@dataclass(frozen=True)
class SafetyConfig:
    watchdog_periods: float = 2.5  # no fresh command for this many periods: motors stop
    command_max_age_s: float = 0.5  # commands stamped longer ago than this are dropped
    collision_distance_m: float = 0.02  # any range this close counts as a collision
    bumper_pin: int | None = None  # a switch to ground, if fitted

    def validate(self, path: str) -> None:
        check(self.watchdog_periods >= 1, f"{path}.watchdog_periods", f"must be at least 1, got {self.watchdog_periods}")
        check(self.command_max_age_s > 0, f"{path}.command_max_age_s", "must be positive")
        if self.bumper_pin is not None:
            _pins(f"{path}.bumper_pin", (self.bumper_pin,))


@dataclass(frozen=True)
class RobotConfig:
    period_s: float = 0.2
    motors: MotorConfig = field(default_factory=MotorConfig)
    drive: DriveConfig = field(default_factory=DriveConfig)
    ranges: RangeSensorsConfig = field(default_factory=RangeSensorsConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)

    def validate(self, path: str) -> None:
        check(self.period_s > 0, f"{path}.period_s", f"must be positive, got {self.period_s}")
        used = list(self.motors.left_pins + self.motors.right_pins)
        if self.ranges.kind == "vl53l0x":
            used += list(self.ranges.xshut_pins)
        if self.ranges.kind == "hcsr04":
            used += list(self.ranges.trigger_pins + self.ranges.echo_pins)
        if self.safety.bumper_pin is not None:
            used.append(self.safety.bumper_pin)
        clashes = sorted({p for p in used if used.count(p) > 1})
        check(not clashes, path, f"GPIO {', '.join(map(str, clashes))} used twice")
