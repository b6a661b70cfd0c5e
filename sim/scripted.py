"""Hand-written policies: a baseline to compare learning against, and the demo before training."""

from __future__ import annotations

import numpy as np

FORWARD, RIGHT, LEFT, BACKWARD = 0, 1, 2, 3


class CentreKeeper:
    """Steers away from the nearer side wall using the two front-diagonal range sensors.

    Sensors are counter-clockwise from the front: index 1 looks front-left, index
    ``count - 1`` front-right. Drives forward while the two agree within ``tolerance_m``.
    """

    def __init__(self, tolerance_m: float = 0.03, max_m: float = 0.7):
        self.tolerance_m = tolerance_m
        self.max_m = max_m

    def reset(self) -> None:
        pass

    def __call__(self, observation: dict[str, np.ndarray]) -> int:
        ranges = np.minimum(observation["range"], self.max_m)
        left, right = ranges[1], ranges[-1]
        if left - right > self.tolerance_m:
            return LEFT
        if right - left > self.tolerance_m:
            return RIGHT
        return FORWARD


class RandomPolicy:
    def __init__(self, seed: int = 0):
        self.rng = np.random.default_rng(seed)

    def reset(self) -> None:
        pass

    def __call__(self, observation: dict[str, np.ndarray]) -> int:
        return int(self.rng.integers(4))
