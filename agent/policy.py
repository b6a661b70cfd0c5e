"""A Q-function as a policy for one robot: camera in, action out."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch

from agent.config import TrainConfig
from agent.dqn import learner_precision, resolve_device
from agent.network import QNetwork
from agent.preprocess import Preprocessor, RobotFrames

QValues = Callable[[np.ndarray], torch.Tensor]  # (N, k, h, w) uint8 frames -> (N, 4) Q-values


class TorchPolicy:
    def __init__(self, config: TrainConfig, q_values: QValues, epsilon: float = 0.0, seed: int = 0):
        self.frames = RobotFrames(config.observation, config.sim.image_shape)
        self.q_values = q_values
        self.epsilon = epsilon
        self.rng = np.random.default_rng(seed)

    @classmethod
    def from_state(cls, config: TrainConfig, state: dict, device: str = "cpu", epsilon: float = 0.0) -> TorchPolicy:
        frame_shape = Preprocessor(config.observation, config.sim.image_shape).frame_shape
        network = QNetwork(config.observation.frame_stack, *frame_shape)
        network.load_state_dict(state)
        device = resolve_device(device)
        _, memory_format = learner_precision(device)  # fp32 in training's layout, so scores match evals.csv
        network.to(device, memory_format=memory_format).eval()

        @torch.no_grad()
        def q_values(frames: np.ndarray) -> torch.Tensor:
            return network(torch.from_numpy(frames).to(device).contiguous(memory_format=memory_format))

        return cls(config, q_values, epsilon)

    def reset(self) -> None:
        self.frames.reset()

    def __call__(self, observation: dict[str, np.ndarray]) -> int:
        stack = self.frames(observation["camera"])
        if self.epsilon > 0 and self.rng.random() < self.epsilon:
            return int(self.rng.integers(4))
        return int(self.q_values(stack).argmax(dim=1).item())
