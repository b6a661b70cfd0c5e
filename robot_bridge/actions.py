"""The four motion primitives of the paper, as velocities held for one control period.

Action ``i`` is executed by holding linear velocity ``v`` (m/s, forward positive) and angular
velocity ``w`` (rad/s, counter-clockwise positive) for ``period_s``. The simulator, the
runtime and the robot bridge all read this one table, so a policy means the same on each.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from robot_bridge.tomlconfig import check, check_positive

ACTION_NAMES = ("forward", "turn_right", "turn_left", "backward")


@dataclass(frozen=True)
class MotionConfig:
    """The paper's primitives: forward 5.0 cm; turns of 7.0 cm travel and 13.2 deg; back 5.0 cm."""

    period_s: float = 0.2
    forward_m: float = 0.05
    turn_travel_m: float = 0.07
    turn_deg: float = 13.2
    backward_m: float = 0.05

    def validate(self, path: str) -> None:
        check(self.period_s > 0, f"{path}.period_s", f"must be positive, got {self.period_s}")
        check_positive(self, path, "forward_m", "turn_travel_m", "backward_m", zero_ok=True)
        check(0 <= self.turn_deg < 180, f"{path}.turn_deg", f"must be in [0, 180), got {self.turn_deg}")

    def table(self) -> np.ndarray:
        """(4, 2) float64: ``[v, w]`` per action, in ACTION_NAMES order."""
        turn_w = math.radians(self.turn_deg) / self.period_s
        turn_v = self.turn_travel_m / self.period_s
        return np.array(
            [
                [self.forward_m / self.period_s, 0.0],
                [turn_v, -turn_w],
                [turn_v, turn_w],
                [-self.backward_m / self.period_s, 0.0],
            ]
        )
