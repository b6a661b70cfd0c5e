"""N robots stepped together, as a gymnasium VectorEnv with same-step autoreset.

Robot ``i`` seeded with ``seeds[i]`` behaves exactly like ``RoadEnv`` reset with that seed and
reset again after every episode end. When an episode ends, the step returns the new
episode's first observation and puts the last one in ``infos["final_obs"]``.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from sim.config import SimConfig
from sim.core import RobotGroup, Simulation, varying_roads
from sim.env import observation_space, resolve_config


class VectorRoadEnv(gym.vector.VectorEnv):
    metadata = {"render_modes": [], "autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(self, num_envs: int, config: SimConfig | None = None, track: str | None = None):
        if num_envs < 1:
            raise ValueError(f"num_envs must be at least 1, got {num_envs}")
        self.config = resolve_config(config, track)
        self.num_envs = num_envs
        self.sim = RobotGroup(self.config, num_envs) if varying_roads(self.config.track) else Simulation(self.config, num_envs)
        self.single_observation_space = observation_space(self.config)
        self.single_action_space = spaces.Discrete(4)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self.rngs = [seeding.np_random()[0] for _ in range(num_envs)]

    @property
    def track_lengths(self) -> np.ndarray:
        """Each robot's road length (m): they differ where episodes draw their roads."""
        return self.sim.track_lengths if isinstance(self.sim, RobotGroup) else np.full(self.num_envs, self.sim.track.length)

    def _observations(self) -> dict[str, np.ndarray]:
        return {"camera": self.sim.images(), "range": self.sim.ranges.astype(np.float32)}

    def _infos(self) -> dict[str, Any]:
        return {
            "pose": self.sim.poses(),
            "progress": self.sim.progress.copy(),
            "laps": self.sim.progress / self.track_lengths,
        }

    def reset(self, *, seed: int | list[int] | None = None, options: dict[str, Any] | None = None):
        seeds: list[int | None] = [None] * self.num_envs
        if seed is not None:
            seeds = [seed + i for i in range(self.num_envs)] if isinstance(seed, int) else list(seed)
            if len(seeds) != self.num_envs:
                raise ValueError(f"expected {self.num_envs} seeds, got {len(seeds)}")
            self.rngs = [seeding.np_random(s)[0] for s in seeds]
        for i in range(self.num_envs):
            self.sim.restart(i, self.rngs[i], seeds[i])
        return self._observations(), self._infos()

    def get_state(self) -> dict:
        """The envs' full state, to continue exactly where they were (checkpoints)."""
        return {"sim": self.sim.snapshot(), "rngs": [rng.bit_generator.state for rng in self.rngs]}

    def set_state(self, state: dict) -> None:
        self.sim.restore(state["sim"])
        for rng, rng_state in zip(self.rngs, state["rngs"]):
            rng.bit_generator.state = rng_state

    def step(self, actions):
        actions = np.asarray(actions, dtype=np.int64).reshape(self.num_envs)
        if actions.min() < 0 or actions.max() > 3:
            raise ValueError(f"actions must be 0, 1, 2 or 3, got {actions}")
        result = self.sim.step(actions, self.rngs)
        terminated = result.collided.copy()
        truncated = (self.sim.episode_steps >= self.config.max_episode_steps) & ~terminated
        observations = self._observations()
        infos = self._infos()
        infos.update(collision=result.collided, far=result.far, progress_delta=result.progress_delta, paper_reward=result.paper_reward)
        done = np.flatnonzero(terminated | truncated)
        if len(done):
            final_obs = np.full(self.num_envs, None, dtype=object)
            final_info = np.full(self.num_envs, None, dtype=object)
            for i in done:
                final_obs[i] = {key: value[i].copy() for key, value in observations.items()}
                final_info[i] = {key: value[i] for key, value in infos.items()}
                self.sim.restart(i, self.rngs[i])
            observations["camera"][done] = self.sim.images(done)
            observations["range"][done] = self.sim.ranges[done]
            infos.update(self._infos())
            infos.update(final_obs=final_obs, _final_obs=terminated | truncated, final_info=final_info, _final_info=terminated | truncated)
        return observations, result.reward.copy(), terminated, truncated, infos
