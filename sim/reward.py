"""The reward, alone: the paper's terms and the progress payment, in numpy only (no pymunk, no
gymnasium), shared by the simulator, the over-zenoh env and the wire scorer.

A step is **far** when every range beam reads at least ``far_distance_m``, and **backward** when
the commanded linear velocity is negative (the paper's backward action, or any twist that
reverses): the one definition of each that every score here uses.
"""

from __future__ import annotations

import numpy as np

from sim.config import RewardConfig


def is_far(ranges, config: RewardConfig) -> np.ndarray:
    """Every beam reads at least far_distance_m; judged on float32 readings, as sent on the wire."""
    return (np.asarray(ranges, dtype=np.float32) >= np.float32(config.far_distance_m)).all(axis=-1)


def is_backward(linear) -> np.ndarray:
    """Whether a step's commanded linear velocity (m/s, forward positive) drives backward."""
    return np.asarray(linear) < 0


def rewards(config: RewardConfig, far, backward, collided, progress_delta) -> tuple[np.ndarray, np.ndarray]:
    """(reward, paper reward): the paper's terms added, -20 alone on collision, plus the progress payment."""
    paper = np.where(far, config.far, config.otherwise) + np.where(backward, config.backward, 0.0)
    paper = np.where(collided, config.collision, paper)
    reward = np.where(collided, paper, paper + config.progress_per_m * np.asarray(progress_delta))
    return reward, paper
