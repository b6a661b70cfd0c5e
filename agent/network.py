"""The paper's Q-network: conv 32@8x8, 2x2 max-pool, conv 32@8x8, 2x2 max-pool, FC 256, 4 Q-values.

Input is the uint8 frame stack (N, k, H, W); scaling to [0, 1] happens inside, so an export
of this module takes uint8 frames exactly as the runtime produces them.
"""

from __future__ import annotations

import torch
from torch import nn


class QNetwork(nn.Module):
    def __init__(self, frame_stack: int, height: int, width: int, num_actions: int = 4, hidden: int = 256):
        super().__init__()
        self.input_shape = (frame_stack, height, width)
        # ReLU after the pooling: the same function as before it (ReLU is monotonic), on a
        # quarter of the values.
        self.features = nn.Sequential(
            nn.Conv2d(frame_stack, 32, kernel_size=8),
            nn.MaxPool2d(2),
            nn.ReLU(),
            nn.Conv2d(32, 32, kernel_size=8),
            nn.MaxPool2d(2),
            nn.ReLU(),
            nn.Flatten(),
        )
        try:
            with torch.no_grad():
                flat = self.features(torch.zeros(1, *self.input_shape)).shape[1]
        except RuntimeError:
            flat = 0
        if flat == 0:
            raise ValueError(f"input {height}x{width} is too small for two 8x8 convolutions with pooling (at least 22x22)")
        self.head = nn.Sequential(nn.Linear(flat, hidden), nn.ReLU(), nn.Linear(hidden, num_actions))

    def forward(self, frames: torch.Tensor) -> torch.Tensor:
        return self.head(self.features(frames.float() * (1.0 / 255.0))).float()
