"""Range readings in metres and as the paper's sensor value (0 far, about 1000 touching)."""

from __future__ import annotations

import numpy as np

PAPER_MAX_VALUE = 1000.0


def paper_value(metres: np.ndarray, min_m: float, max_m: float) -> np.ndarray:
    """Linear map of a distance to the paper's 0..1000: ``min_m`` or nearer reads 1000, beyond ``max_m`` 0."""
    metres = np.asarray(metres, dtype=np.float64)
    value = PAPER_MAX_VALUE * (max_m - np.clip(metres, min_m, max_m)) / (max_m - min_m)
    return np.where(np.isfinite(metres) & (metres <= max_m), value, 0.0)
