"""Range sensors on the body's edge, read from the track's signed-distance map.

Each sensor samples the map every ``step_m`` along its beam (one ``cv2.transform`` and one
``cv2.remap`` per robot) and places the hit at the zero crossing between the last sample on
the road and the first in a wall: within a few millimetres of the wall polygon.
"""

from __future__ import annotations

import math

import numpy as np

from sim.config import RangeConfig, RobotConfig
from sim.track import Track


class RangeSensors:
    def __init__(self, config: RangeConfig, robot: RobotConfig, track: Track, step_m: float = 0.01, angles_rad: np.ndarray | None = None):
        """``count`` sensors every 360/count degrees from forward, counter-clockwise, unless ``angles_rad`` places them."""
        self.config = config
        self.track = track
        self.angles = np.arange(config.count) * (2 * math.pi / config.count) if angles_rad is None else np.asarray(angles_rad, np.float64)
        self.t = np.arange(0.0, config.max_m + step_m, step_m)
        self.step_m = step_m
        reach = robot.body_radius_m + self.t
        direction = np.stack([np.cos(self.angles), np.sin(self.angles)], axis=-1)
        self.local = (direction[:, None, :] * reach[None, :, None]).astype(np.float32)  # (count, K, 2)

    def read(self, poses: np.ndarray) -> np.ndarray:
        """(N, count) metres from the body's edge to the first wall; inf beyond max_m, at least min_m."""
        values = self.track.distances_at(self.local, poses).reshape(-1, len(self.t))
        inside = values <= 0.0
        first = inside.argmax(axis=1)
        before = np.maximum(first - 1, 0)
        rows = np.arange(len(values))
        v0, v1 = values[rows, before], values[rows, first]
        fraction = np.divide(v0, v0 - v1, out=np.zeros_like(v0), where=first > 0)  # 0/0 where the first sample is a wall
        hit = self.t[before] + fraction * self.step_m
        ranges = np.where(inside.any(axis=1) & (hit <= self.config.max_m), hit, np.inf)
        return np.maximum(ranges.reshape(len(poses), -1), self.config.min_m)
