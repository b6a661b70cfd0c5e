"""From a commanded twist to the duty cycle of each motor, within the robot's limits.

The robot's limits (``DriveConfig``: top linear and angular speed, full-duty wheel speed,
acceleration) are applied by these functions alone, on the robot by the bridge and in the
simulator by ``DriveLimits``, so a command the robot would clamp is clamped in both. They take
floats for one robot or numpy arrays for a batch.
"""

from __future__ import annotations

import math

import numpy as np

from robot_bridge.config import DriveConfig


def twist_to_wheels(linear, angular, drive: DriveConfig):
    """Wheel surface speeds (m/s) for a twist, the twist first clamped to the limits; if a
    wheel would exceed full duty, both are scaled down together, keeping the curvature."""
    linear = np.clip(linear, -drive.max_linear_m_s, drive.max_linear_m_s)
    angular = np.clip(angular, -drive.max_angular_rad_s, drive.max_angular_rad_s)
    half = angular * drive.wheel_base_m / 2
    left, right = linear - half, linear + half
    fastest = np.maximum(np.abs(left), np.abs(right))
    scale = drive.full_duty_speed_m_s / np.maximum(fastest, drive.full_duty_speed_m_s)
    return left * scale, right * scale


def wheels_to_twist(left, right, drive: DriveConfig):
    """(linear m/s, angular rad/s) of a robot whose wheels roll at ``left`` and ``right``."""
    return (left + right) / 2, (right - left) / drive.wheel_base_m


def wheel_angular_speed(surface_speed: float, drive: DriveConfig) -> float:
    """rad/s of a wheel rolling at ``surface_speed``."""
    return surface_speed / drive.wheel_radius_m


def fastest_twist(drive: DriveConfig) -> tuple[float, float]:
    """The largest |linear| and |angular| speed that the limits let through."""
    wheel = min(drive.full_duty_speed_m_s, drive.max_linear_m_s + drive.max_angular_rad_s * drive.wheel_base_m / 2)
    return min(drive.max_linear_m_s, wheel), min(drive.max_angular_rad_s, 2 * wheel / drive.wheel_base_m)


class SlewLimiter:
    """Limits how fast each wheel's speed may change: at most max_acceleration x dt per update.

    ``shape`` is () for one robot, (N,) for a batch; ``reset`` stops all wheels, or those of
    the robots in ``which``."""

    def __init__(self, drive: DriveConfig, shape: tuple[int, ...] = ()):
        self.drive = drive
        self.left = np.zeros(shape)
        self.right = np.zeros(shape)

    def __call__(self, left, right, dt: float):
        step = self.drive.max_acceleration_m_s2 * dt
        self.left = self.left + np.clip(left - self.left, -step, step)
        self.right = self.right + np.clip(right - self.right, -step, step)
        return self.left, self.right

    def ramp(self, left, right, dt: float, steps: int):
        """The wheel speeds over ``steps`` updates ``dt`` apart towards ``left`` and ``right``:
        two (steps, *shape) arrays; the limiter ends at the last."""
        reach = self.drive.max_acceleration_m_s2 * dt * np.arange(1, steps + 1).reshape(-1, *([1] * np.ndim(self.left)))
        lefts = self.left + np.clip(left - self.left, -reach, reach)  # k + 1 updates' worth of change by update k
        rights = self.right + np.clip(right - self.right, -reach, reach)
        self.left, self.right = lefts[-1].copy(), rights[-1].copy()
        return lefts, rights

    def settled(self, left, right) -> bool:
        """Whether the wheels already roll at ``left`` and ``right``."""
        return bool(np.all(self.left == left) and np.all(self.right == right))

    def reset(self, which=None) -> None:
        if which is None:
            self.left, self.right = np.zeros_like(self.left), np.zeros_like(self.right)
        else:
            self.left[which] = 0.0
            self.right[which] = 0.0


def duties(left: float, right: float, drive: DriveConfig) -> tuple[float, float]:
    """Wheel speeds to signed duty cycles in [-1, 1], with calibration gains and dead band."""

    def one(speed: float, gain: float) -> float:
        duty = max(-1.0, min(1.0, gain * float(speed) / drive.full_duty_speed_m_s))
        if duty != 0.0 and abs(duty) < drive.min_duty:
            duty = math.copysign(drive.min_duty, duty)
        return duty

    return one(left, drive.left_gain), one(right, drive.right_gain)
