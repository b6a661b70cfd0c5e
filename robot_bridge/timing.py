"""Latencies measured where a robot measures them, kept for a status line and a benchmark."""

from __future__ import annotations

import collections

import numpy as np


class Latencies:
    """The last ``history`` samples (milliseconds) of each named latency, and their p50 and p99."""

    def __init__(self, names: tuple[str, ...], history: int = 1000):
        self.samples = {name: collections.deque(maxlen=history) for name in names}

    def add(self, name: str, milliseconds: float) -> None:
        self.samples[name].append(milliseconds)

    def summary(self) -> dict[str, dict[str, float]]:
        """``{name: {"p50": ms, "p99": ms, "count": n}}`` for each latency with samples."""
        out = {}
        for name, values in self.samples.items():
            if values:
                p50, p99 = np.percentile(np.fromiter(values, float), [50, 99])
                out[name] = {"p50": round(float(p50), 2), "p99": round(float(p99), 2), "count": len(values)}
        return out

    def text(self) -> str:
        """``name p50/p99 ms`` of each latency with samples, comma separated."""
        return ", ".join(f"{name} {s['p50']:.1f}/{s['p99']:.1f}" for name, s in self.summary().items())
