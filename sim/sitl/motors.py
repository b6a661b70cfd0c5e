"""A DC motor and its wheel, driven by the duty cycle on the mock pins the bridge's drive train sets."""

from __future__ import annotations

import math


class SimulatedMotor:
    """Reads the H-bridge's inputs as wired (``pwm-pair``: forward and backward PWM pins;
    ``phase-enable``: a direction pin and a PWM pin) and turns them into the wheel's speed
    along the robot's forward direction, m/s."""

    def __init__(self, factory, driver: str, pins: tuple[int, int], mirrored: bool, full_duty_speed_m_s: float,
                 gain: float, bias_m_s: float, dead_band: float, time_constant_s: float):  # fmt: skip
        self.driver = driver
        self.pins = [factory.pin(pin) for pin in pins]
        self.direction = -1.0 if mirrored else 1.0
        self.full_duty_speed_m_s, self.gain, self.bias_m_s = full_duty_speed_m_s, gain, bias_m_s
        self.dead_band, self.time_constant_s = dead_band, time_constant_s
        self.speed = 0.0

    def duty(self) -> float:
        """The signed duty the motor gets, in its own forward sense."""
        first, second = (float(pin.state) for pin in self.pins)
        if self.driver == "phase-enable":
            return -second if first else second
        return first - second

    def step(self, dt: float) -> float:
        duty = self.duty()
        target = 0.0
        if abs(duty) > self.dead_band:
            target = self.direction * self.gain * self.full_duty_speed_m_s * duty + self.bias_m_s
        self.speed += (target - self.speed) * (1.0 - math.exp(-dt / self.time_constant_s))
        if target == 0.0 and abs(self.speed) < 1e-4:  # at rest, not creeping on for ever
            self.speed = 0.0
        return self.speed

    def stop(self) -> None:
        self.speed = 0.0
