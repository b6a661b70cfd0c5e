"""A Q-function as a policy for one robot: camera in, action out."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from agent.checkpoint import SavedNetwork
from agent.config import TrainConfig
from agent.dqn import learner_precision, resolve_device
from agent.network import QNetwork
from agent.preprocess import Preprocessor, RobotFrames
from robot_bridge.tomlconfig import from_dict

QValues = Callable[[np.ndarray], torch.Tensor]  # (N, k, h, w) uint8 frames -> (N, 4) Q-values


class TorchPolicy:
    def __init__(self, config: TrainConfig, q_values: QValues, epsilon: float = 0.0, seed: int = 0, label: str = "policy"):
        self.config = config
        self.label = label
        self.frames = RobotFrames(config.observation, config.sim.image_shape)
        self.q_values = q_values
        self.epsilon = epsilon
        self.rng = np.random.default_rng(seed)

    @classmethod
    def load(cls, target: str | Path, device: str = "cpu", epsilon: float | None = None) -> TorchPolicy:
        """A run's network (its best.pt, else its latest checkpoint; or a checkpoint file), acting
        with the run's evaluation epsilon unless ``epsilon`` is given."""
        saved = SavedNetwork.load(target)
        config = from_dict(TrainConfig, saved.config)
        epsilon = config.evaluation.epsilon if epsilon is None else epsilon
        return cls.from_state(config, saved.network, device, epsilon, label=saved.label)

    @classmethod
    def from_state(cls, config: TrainConfig, state: dict, device: str = "cpu", epsilon: float = 0.0, label: str = "policy") -> TorchPolicy:
        frame_shape = Preprocessor(config.observation, config.sim.image_shape).frame_shape
        network = QNetwork(config.observation.frame_stack, *frame_shape)
        network.load_state_dict(state)
        device = resolve_device(device)
        _, memory_format = learner_precision(device)  # fp32 in training's layout, so scores match evals.csv
        network.to(device, memory_format=memory_format).eval()

        @torch.no_grad()
        def q_values(frames: np.ndarray) -> torch.Tensor:
            return network(torch.from_numpy(frames).to(device).contiguous(memory_format=memory_format))

        return cls(config, q_values, epsilon, label=label)

    def reset(self) -> None:
        self.frames.reset()

    def __call__(self, observation: dict[str, np.ndarray]) -> int:
        stack = self.frames(observation["camera"])
        if self.epsilon > 0 and self.rng.random() < self.epsilon:
            return int(self.rng.integers(4))
        return int(self.q_values(stack).argmax(dim=1).item())
