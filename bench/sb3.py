"""stable-baselines3's DQN on our env with our network: what the benches compare against."""

from __future__ import annotations

import numpy as np


def gray_stacks(sim_config=None, frames: int = 4):
    """A RoadEnv whose observation is the last ``frames`` gray frames, (frames, 30, 50) uint8:
    what our learner sees, as an image space stable-baselines3 recognises."""
    import gymnasium as gym
    from gymnasium.wrappers import FrameStackObservation

    from agent.preprocess import to_gray
    from sim import RoadEnv

    class Gray(gym.ObservationWrapper):
        def __init__(self, env):
            super().__init__(env)
            h, w, _ = env.observation_space["camera"].shape
            self.observation_space = gym.spaces.Box(0, 255, (h, w), np.uint8)

        def observation(self, observation):
            return to_gray(observation["camera"])

    return FrameStackObservation(Gray(RoadEnv(sim_config)), frames)


def paper_features():
    """The paper's CNN up to its 256-unit layer, as a features extractor; stable-baselines3
    scales the frames to [0, 1] first and adds the 4-way output layer."""
    import torch
    from stable_baselines3.common.torch_layers import BaseFeaturesExtractor

    from agent.network import QNetwork

    class PaperFeatures(BaseFeaturesExtractor):
        def __init__(self, observation_space):
            super().__init__(observation_space, features_dim=256)
            network = QNetwork(*observation_space.shape)
            self.body = torch.nn.Sequential(network.features, network.head[0], network.head[1])

        def forward(self, observations):
            return self.body(observations)

    return PaperFeatures


class GreedyPolicy:
    """A stable-baselines3 DQN as a policy for agent.evaluation.evaluate: RoadEnv observations
    in, the action of the largest Q-value (or a random one with probability ``epsilon``) out."""

    def __init__(self, model, epsilon: float = 0.0, seed: int = 0, frames: int = 4):
        from agent.preprocess import to_gray

        self.model, self.epsilon, self.frames = model, epsilon, frames
        self.rng = np.random.default_rng(seed)
        self.to_gray = to_gray
        self.stack: list[np.ndarray] = []

    def reset(self) -> None:
        self.stack = []

    def __call__(self, observation) -> int:
        frame = self.to_gray(observation["camera"])
        # as gymnasium's FrameStackObservation stacks: k copies of an episode's first frame, then the last k
        self.stack = self.stack[1:] + [frame] if self.stack else [frame] * self.frames
        if self.epsilon > 0 and self.rng.random() < self.epsilon:
            return int(self.rng.integers(4))
        action, _ = self.model.predict(np.stack(self.stack)[None], deterministic=True)
        return int(action[0])
