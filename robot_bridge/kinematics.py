"""From a commanded twist to the duty cycle of each motor, within the robot's limits."""

from __future__ import annotations

import math

from robot_bridge.config import DriveConfig


def twist_to_wheels(linear: float, angular: float, drive: DriveConfig) -> tuple[float, float]:
    """Wheel surface speeds (m/s) for a twist, the twist first clamped to the limits; if a
    wheel would exceed full duty, both are scaled down together, keeping the curvature."""
    linear = max(-drive.max_linear_m_s, min(drive.max_linear_m_s, linear))
    angular = max(-drive.max_angular_rad_s, min(drive.max_angular_rad_s, angular))
    half = angular * drive.wheel_base_m / 2
    left, right = linear - half, linear + half
    fastest = max(abs(left), abs(right))
    if fastest > drive.full_duty_speed_m_s:
        scale = drive.full_duty_speed_m_s / fastest
        left, right = left * scale, right * scale
    return left, right


def wheel_angular_speed(surface_speed: float, drive: DriveConfig) -> float:
    """rad/s of a wheel rolling at ``surface_speed``."""
    return surface_speed / drive.wheel_radius_m


class SlewLimiter:
    """Limits how fast each wheel's speed may change: at most max_acceleration x dt per update."""

    def __init__(self, drive: DriveConfig):
        self.drive = drive
        self.left = self.right = 0.0

    def __call__(self, left: float, right: float, dt: float) -> tuple[float, float]:
        step = self.drive.max_acceleration_m_s2 * dt
        self.left += max(-step, min(step, left - self.left))
        self.right += max(-step, min(step, right - self.right))
        return self.left, self.right

    def reset(self) -> None:
        self.left = self.right = 0.0


def duties(left: float, right: float, drive: DriveConfig) -> tuple[float, float]:
    """Wheel speeds to signed duty cycles in [-1, 1], with calibration gains and dead band."""

    def one(speed: float, gain: float) -> float:
        duty = max(-1.0, min(1.0, gain * speed / drive.full_duty_speed_m_s))
        if duty != 0.0 and abs(duty) < drive.min_duty:
            duty = math.copysign(drive.min_duty, duty)
        return duty

    return one(left, drive.left_gain), one(right, drive.right_gain)
