"""The paper's Q-network: conv 32@8x8, 2x2 max-pool, conv 32@8x8, 2x2 max-pool, FC 256, 4 Q-values.

Input is the uint8 frame stack (N, k, H, W); scaling to [0, 1] happens inside, so an export
of this module takes uint8 frames exactly as the runtime produces them.
"""

from __future__ import annotations

import torch
from torch import nn


class MaxPool2x2(nn.MaxPool2d):
    """``nn.MaxPool2d(2)``. Where no gradient will flow and the input is large (the target
    network's batch at the first pooling), the same maxima come from four strided views,
    without the argmax indices max_pool2d also writes (an int64 per input): about half the
    time. Small inputs, training and export take max_pool2d itself."""

    def __init__(self):
        super().__init__(2)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if torch.compiler.is_compiling() or torch.onnx.is_in_onnx_export() or x.requires_grad or x.numel() < 1 << 17:
            return super().forward(x)
        h, w = x.shape[2] // 2 * 2, x.shape[3] // 2 * 2
        rows = torch.maximum(x[:, :, 0:h:2, :w], x[:, :, 1:h:2, :w])
        return torch.maximum(rows[..., 0::2], rows[..., 1::2])


class QNetwork(nn.Module):
    def __init__(self, frame_stack: int, height: int, width: int, num_actions: int = 4, hidden: int = 256):
        super().__init__()
        self.input_shape = (frame_stack, height, width)
        # ReLU after the pooling: the same function as before it (ReLU is monotonic), on a
        # quarter of the values.
        self.features = nn.Sequential(
            nn.Conv2d(frame_stack, 32, kernel_size=8),
            MaxPool2x2(),
            nn.ReLU(),
            nn.Conv2d(32, 32, kernel_size=8),
            MaxPool2x2(),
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
