"""The paper's Q-network: conv 32@8x8, 2x2 max-pool, conv 32@8x8, 2x2 max-pool, FC 256, 4 Q-values.

Input is the uint8 frame stack (N, k, H, W); scaling to [0, 1] happens inside, so an export
of this module takes uint8 frames exactly as the runtime produces them.

The poolings round down, so for some frame sizes the last row or column of a frame never
reaches the output (for 50x30 frames: row 29 and column 49). The network does not read them:
the same function, on less work (6.6 % of conv1's for 50x30, in every forward and backward pass).
"""

from __future__ import annotations

import torch
from torch import nn

from robot_bridge.actions import ACTION_NAMES


class MaxPool2x2(nn.MaxPool2d):
    """``nn.MaxPool2d(2)``. Where no gradient will flow and the input is large (the target
    network's batch, or Double DQN's pass over the next states, at the first pooling), the
    same maxima come from four strided views, without the argmax indices max_pool2d also
    writes (an int64 per input): about half the time. Small inputs, training and export take
    max_pool2d itself."""

    def __init__(self):
        super().__init__(2)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if torch.compiler.is_compiling() or torch.onnx.is_in_onnx_export() or x.requires_grad or x.numel() < 1 << 17:
            return super().forward(x)
        h, w = x.shape[2] // 2 * 2, x.shape[3] // 2 * 2
        rows = torch.maximum(x[:, :, 0:h:2, :w], x[:, :, 1:h:2, :w])
        return torch.maximum(rows[..., 0::2], rows[..., 1::2])


def used_input_size(size: int, kernel: int = 8) -> int:
    """The rows (or columns) of a ``size``-long input that reach the output of two valid
    ``kernel``-wide convolutions, each followed by a 2x2 pooling that rounds down."""
    pooled = ((size - kernel + 1) // 2 - kernel + 1) // 2
    return 2 * (2 * pooled + kernel - 1) + kernel - 1


class QNetwork(nn.Module):
    def __init__(self, frame_stack: int, height: int, width: int, num_actions: int = len(ACTION_NAMES), hidden: int = 256):
        super().__init__()
        self.input_shape = (frame_stack, height, width)
        self.used_height, self.used_width = used_input_size(height), used_input_size(width)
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
        frames = frames[..., : self.used_height, : self.used_width]
        return self.head(self.features(frames.float() * (1.0 / 255.0))).float()
